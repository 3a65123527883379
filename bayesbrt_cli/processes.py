"""Worker processes that never outlive the stage that started them.

A worker pool's processes (replay's loky workers, ingest's process pool) block on a queue
while their parent works; when the parent is killed (``kill -9``, the OOM killer, a
closed terminal) nobody tells them, and a worker in the middle of a long JAX solve runs
on. :func:`exit_with_parent` starts, once per process, a daemon thread that watches the
parent's process id and ends the worker at once when the parent is gone (a Linux child
is then re-parented, so ``os.getppid()`` changes).
"""

from __future__ import annotations

import os
import threading

__all__ = ["exit_with_parent"]

POLL_S = 0.25  # how often a worker checks its parent: it exits within this after the parent
_watching: list[int] = []  # the pid of this process once its watcher runs (fork-safe)


def exit_with_parent(poll_s: float = POLL_S) -> None:
    """In a worker process: exit (status 1, no cleanup: the parent owns every output, and
    each output is written atomically) as soon as the process that started it dies.
    Idempotent. Call it only in a worker: in a stage's own process it would tie the run
    to its shell."""
    pid = os.getpid()
    if _watching == [pid]:
        return
    parent = os.getppid()
    if parent <= 1:  # already orphaned, or the init process itself
        os._exit(1)
    _watching[:] = [pid]

    def watch() -> None:
        event = threading.Event()
        while not event.wait(poll_s):
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="bayesbrt-exit-with-parent", daemon=True).start()
