"""Worker processes that never outlive the stage that started them.

A worker pool's processes (replay's and build-bank's loky workers, ingest's process pool)
block on a queue or sit in a long JAX solve while their parent works; when the parent is
killed (``kill -9``, the OOM killer, a closed terminal) nobody tells them. So a stage
starts its pools inside :func:`owned_workers`, which names it in the environment the
workers inherit (``BAYESBRT_OWNER_PID``), and a worker watches that process from a daemon
thread, started as soon as the worker imports this package (:func:`exit_with_owner` runs
at import), and exits at once when the owner is gone: its process id no longer exists,
is a zombie, or (for a direct child) the worker was re-parented.
"""

from __future__ import annotations

import contextlib
import gc
import importlib.util
import multiprocessing
import os
import re
import shutil
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

from bayesbrt_cli.errors import UsageError
from bayesbrt_cli.vocab import BACKENDS, Backend

__all__ = [
    "HELPER_THREAD",
    "OWNER_ENV",
    "GracefulInterrupt",
    "available_cores",
    "available_memory",
    "cap_workers",
    "check_backend",
    "check_workers",
    "discard_stdout",
    "exit_with_owner",
    "free_disk",
    "in_dropping_context",
    "in_worker",
    "owned_workers",
    "run_in_workers",
    "thread_pool",
    "worker_count",
    "worker_pool",
]

OWNER_ENV = "BAYESBRT_OWNER_PID"
POLL_S = 0.25  # how often a worker checks its owner: it exits within this after the owner
_watching: list[int] = []  # the pid of this process once its watcher runs (fork-safe)


@contextlib.contextmanager
def owned_workers() -> Iterator[None]:
    """Start worker pools inside this: every process started meanwhile (and its own
    children) exits when this process dies."""
    before = os.environ.get(OWNER_ENV)
    os.environ[OWNER_ENV] = str(os.getpid())
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(OWNER_ENV, None)
        else:
            os.environ[OWNER_ENV] = before


def _owner_gone(owner: int, parent_at_start: int) -> bool:
    if parent_at_start == owner and os.getppid() != owner:
        return True  # a direct child, re-parented: the owner has exited
    try:
        os.kill(owner, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False  # exists (another user's process cannot be ours, but be safe)
    try:  # Linux: a killed owner nobody has reaped yet is a zombie
        state = Path(f"/proc/{owner}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state in ("Z", "X")


def exit_with_owner(poll_s: float = POLL_S) -> None:
    """In a process started under :func:`owned_workers` (a worker): exit (status 1, no
    cleanup: the owner writes every output, each atomically) as soon as the owner dies.
    Idempotent; a no-op in a process not started under :func:`owned_workers`, and in the
    owner itself."""
    pid = os.getpid()
    text = os.environ.get(OWNER_ENV, "")
    if _watching == [pid] or not text.isdigit() or int(text) == pid:
        return
    owner, parent_at_start = int(text), os.getppid()
    _watching[:] = [pid]
    if threading.current_thread() is threading.main_thread() and callable(
        signal.getsignal(signal.SIGTERM)
    ):  # the owner's handler (SIGTERM as Ctrl-C), inherited through a fork: a worker
        # stops at SIGTERM (a pool's terminate()) instead of raising in its task
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if _owner_gone(owner, parent_at_start):
        os._exit(1)

    def watch() -> None:
        event = threading.Event()
        while not event.wait(poll_s):
            if _owner_gone(owner, parent_at_start):
                os._exit(1)

    threading.Thread(target=watch, name="bayesbrt-exit-with-owner", daemon=True).start()


def in_dropping_context(frame) -> bool:
    """Whether the interrupted ``frame`` runs inside a garbage-collection callback (JAX's
    ``_xla_gc_callback``) or a ``__del__``, where Python prints an exception raised there
    ("Exception ignored in") and drops it, or is the import system's own code (such as
    the weakref callback that drops a module lock: an exception between its lock's
    acquire and release would leave the import lock held). A signal handler raises
    KeyboardInterrupt only outside these (build-bank's ``GracefulInterrupt`` raises it at its
    next check, the CLI's handler delivers the signal again shortly after)."""
    if frame is not None and frame.f_code.co_filename.startswith("<frozen importlib"):
        return True
    callbacks = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        if frame.f_code in callbacks or frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


HELPER_THREAD = "bayesbrt-solve"  # the helper thread of GracefulInterrupt.run


class GracefulInterrupt:
    """Ctrl-C during a long computation (a bank's build), handled so that it always stops
    within about a second and never half-writes a file.

    Python runs a SIGINT handler only on the main thread, between bytecodes: a compiled
    JAX call (XLA compiling for seconds, a solve for minutes) holds it, and the
    KeyboardInterrupt of the default handler can land in a garbage-collection callback
    (JAX's ``_xla_gc_callback``), where it is printed and dropped. So, while the work
    runs: the handler records the request and raises, except inside a gc callback or a
    ``__del__`` (where the exception would be printed and dropped) or the import system's
    own code; one dropped where it cannot tell (a weakref callback) is not printed
    (``sys.unraisablehook``, restored at the end) and stands; :meth:`check` raises
    wherever the work polls it (between solver chunks, files written, and every 0.05 s
    while a call runs on :meth:`run`'s helper thread, which polls :meth:`check` between
    chunks of steps) while this one waits in short, interruptible waits; :meth:`deferred`
    holds the interrupt while a file and its sidecar are written. SIGTERM (``kill``, a
    scheduler's stop) is handled the same way. The previous handlers are restored at the
    end. Not installed off the main thread, or where SIGINT is ignored (``nohup``);
    SIGTERM's only where it is not ignored."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self.installed = False
        self._previous: dict = {}
        self._previous_hook = None
        self._holding = 0

    def __enter__(self) -> GracefulInterrupt:
        if threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
                for signum in self.SIGNALS:
                    previous = signal.getsignal(signum)
                    if previous is not signal.SIG_IGN:
                        self._previous[signum] = previous
                        signal.signal(signum, self._handle)
                self._previous_hook = sys.unraisablehook
                sys.unraisablehook = self._unraisable
                self.installed = True
        return self

    def __exit__(self, *exc) -> None:
        if self.installed:
            for signum, previous in self._previous.items():
                signal.signal(signum, previous if previous is not None else signal.SIG_DFL)
            self._previous.clear()
            sys.unraisablehook = self._previous_hook
            self.installed = False

    def _unraisable(self, unraisable) -> None:
        """Where the interrupt still landed in a context that drops exceptions (a weakref
        callback that :func:`in_dropping_context` cannot tell),
        nothing is printed: the request stands and the next :meth:`check` raises it."""
        if not (self.requested and unraisable.exc_type is KeyboardInterrupt):
            self._previous_hook(unraisable)

    def _handle(self, signum, frame) -> None:
        self.requested = True
        if not self._holding and not in_dropping_context(frame):
            raise KeyboardInterrupt

    def check(self) -> None:
        if self.requested:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def deferred(self):
        """A block that finishes before an interrupt is raised (a file and its sidecar)."""
        self._holding += 1
        try:
            yield
        finally:
            self._holding -= 1
        self.check()

    def run(self, fn: Callable, *args, **kwargs):
        """``fn(*args, **kwargs)`` on a helper thread while this one waits; ``fn`` must
        poll :meth:`check` (the solver's ``between_chunks``) to stop once interrupted. The
        helper is not a daemon: an exit waits for its current chunk (or compilation)
        unless the CLI leaves at once (``os._exit``, as ``build-bank`` does with one
        worker)."""
        if not self.installed:
            return fn(*args, **kwargs)
        result: dict = {}
        finished = threading.Event()

        def target() -> None:
            # SIGINT and SIGTERM are for the main thread: none reaches XLA's (EINTR)
            signal.pthread_sigmask(signal.SIG_BLOCK, set(GracefulInterrupt.SIGNALS))
            try:
                result["value"] = fn(*args, **kwargs)
            except BaseException as err:  # handed to the waiting thread
                result["error"] = err
            finally:
                finished.set()

        helper = threading.Thread(target=target, name=HELPER_THREAD)
        with self.deferred():  # not inside start(): a helper left starting is never joined
            helper.start()
        # wait on an Event, not on join(timeout): a KeyboardInterrupt raised inside
        # Thread.join can mark a running thread stopped (CPython 3.11, bpo-45274's
        # cleanup), and the interpreter's exit then kills it mid-compilation (abort)
        while not finished.wait(0.05):
            self.check()
        helper.join()
        if "error" in result:
            raise result["error"]
        return result["value"]


def available_memory() -> tuple[int | None, str]:
    """(bytes this process may allocate now, where the number comes from): /proc/meminfo's
    MemAvailable, else the physical memory (os.sysconf), capped by a cgroup v2 limit."""
    available, source = None, "unknown"
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                available, source = int(line.split()[1]) * 1024, "MemAvailable"
    except (OSError, ValueError, IndexError):
        pass
    if available is None:
        try:
            available = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
            source = "physical memory"
        except (ValueError, OSError, AttributeError):
            return None, source
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit != "max":
            room = int(limit) - int(Path("/sys/fs/cgroup/memory.current").read_text())
            if room < available:
                available, source = max(room, 0), "the cgroup's memory.max"
    except (OSError, ValueError):
        pass
    return available, source


def free_disk(folder: Path) -> int | None:
    """Free bytes on the file system that will hold ``folder`` (its nearest existing
    ancestor), or None where it cannot be told."""
    folder = Path(folder).absolute()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None


def discard_stdout() -> None:
    """From here on, this process's standard output (file descriptor 1) goes to the null
    device: what is still buffered for a stdout that failed (a full disk, a closed pipe)
    is flushed there at exit instead of failing again. A no-op where stdout has no file
    descriptor (a test's captured stream)."""
    with contextlib.suppress(OSError, ValueError):
        fd = sys.stdout.fileno()
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, fd)
        finally:
            os.close(devnull)


def check_workers(workers, option: str = "--workers") -> int:
    """``workers`` if it is a whole number >= 1, else the UsageError every stage gives."""

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise UsageError(f"{option} must be a whole number >= 1, got {workers!r}")
    return workers


def available_cores() -> int:
    """The CPU cores this process may use: its affinity mask and a container's CPU quota
    counted (joblib's count), at least 1."""
    from joblib import cpu_count

    return max(1, int(cpu_count()))


def cap_workers(
    requested: int,
    work: int,
    option: str,
    unit: tuple[str, str],
    cores: int | None = None,
    say: Callable[[str], object] | None = None,
) -> int:
    """The worker processes to start: ``requested``, but no more than the ``work`` (the
    tasks: shards, entries, files, interactions) and this machine's cores (a process per
    core is the parallelism; more only cost memory and start-up). Where it lowers an
    explicit count it says so in one line (on stderr unless ``say``), e.g.
    ``--workers 100000 capped to 2 (2 cores, 5 shards)``. ``unit`` is the task's name,
    singular and plural. At least 1 (this process)."""
    cores = available_cores() if cores is None else max(1, cores)
    count = max(1, min(requested, work, cores))
    if count < requested and work > 0:  # (no work: no worker starts, nothing to say)
        tasks = f"{work} {unit[0] if work == 1 else unit[1]}"
        line = (
            f"{option} {requested} capped to {count} "
            f"({cores} core{'' if cores == 1 else 's'}, {tasks})"
        )
        if say is None:
            print(line, file=sys.stderr, flush=True)
        else:
            say(line)
    return count


class _InlineExecutor:
    """The part of :class:`ThreadPoolExecutor` used here, running each call at submit."""

    def submit(self, fn: Callable, /, *args, **kwargs) -> Future:
        future: Future = Future()
        future.set_result(fn(*args, **kwargs))  # an exception propagates at once
        return future

    def shutdown(self, wait: bool = True) -> None:
        del wait

    def __enter__(self) -> _InlineExecutor:
        return self

    def __exit__(self, *exc) -> None:
        pass


def thread_pool(threads: bool, max_workers: int) -> ThreadPoolExecutor | _InlineExecutor:
    """Threads for a process that has the machine to itself; inline calls in a worker of a
    parallel ingest, whose sibling workers already occupy the other cores (there the
    threads only added thread starts and GIL hand-offs: ~10 % of the time)."""
    return ThreadPoolExecutor(max_workers=max_workers) if threads else _InlineExecutor()


def worker_count(
    n_jobs: int,
    n_tasks: int,
    unit: tuple[str, str] = ("task", "tasks"),
    say: bool = True,
    option: str = "--workers",
) -> int:
    """Worker processes for ``n_tasks`` tasks (``unit``: their name, singular and plural):
    ``n_jobs``, or as joblib counts a negative one (-1: every core); never more than the
    tasks or the cores (with ``say``, one line on stderr where an explicit count is
    lowered: :func:`cap_workers`); 1: none (this process)."""
    cores = os.cpu_count() or 1
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int):
        raise UsageError(f"{option} must be a whole number, got {n_jobs!r}")
    if n_jobs == 0 or (n_jobs < 0 and cores + 1 + n_jobs < 1):
        raise UsageError(
            f"{option} {n_jobs} leaves no worker on this machine's {cores} core(s) "
            f"(1: no worker processes; -1: one per core; -k: all but k - 1; "
            f"at least -{cores} here)"
        )
    quiet = None if say and n_jobs > 0 else (lambda line: None)
    if n_jobs < 0:
        n_jobs = cores + 1 + n_jobs
    return cap_workers(n_jobs, n_tasks, option, unit, cores, say=quiet)


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """A process pool (ingest's, over files). On Linux its processes are forked, so they
    start with the caller's modules already imported: a spawned worker (joblib's loky)
    took 0.5-1 s to start and import numpy, pyarrow and the stage before its first task.
    They fork at the first submit, so submit while this process has no other thread (a
    progress bar starts one); elsewhere they are spawned (fork is unsafe on macOS and
    missing on Windows)."""
    # not after JAX is loaded (a test run, a caller that solved something): its threads
    # make a fork unsafe, so such a process spawns its workers
    method = "fork" if sys.platform.startswith("linux") and "jax" not in sys.modules else "spawn"
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context(method),
        initializer=exit_with_owner,  # no worker outlives a killed stage
    )


# [scheme://]host:port, the form a Dask scheduler's address takes (tcp://10.0.0.5:8786)
_LABEL = r"[A-Za-z0-9_](?:[A-Za-z0-9_-]*[A-Za-z0-9_])?"
_SCHEDULER = re.compile(
    rf"(?:(?P<scheme>tcp|tls|ws|wss|ucx)://)?"
    rf"(?P<host>{_LABEL}(?:\.{_LABEL})*|\[[0-9A-Fa-f:.]+\]):(?P<port>[0-9]{{1,5}})"
)


def check_backend(backend: str, scheduler: str | None) -> None:
    """Refuse, before any work (UsageError, exit 2), a ``--backend`` other than loky or
    dask, a ``--scheduler`` without ``--backend dask``, a scheduler address that is not
    ``[tcp|tls|ws|wss|ucx://]HOST:PORT`` (port 1-65535), and ``--backend dask`` where
    dask.distributed is not installed. Whether the scheduler answers is known only when
    the stage connects (then UsageError too)."""
    if backend not in BACKENDS:
        raise UsageError(f"--backend must be one of {BACKENDS}, got {backend!r}")
    if scheduler is not None and backend != Backend.DASK:
        raise UsageError("--scheduler needs --backend dask")
    if scheduler is not None:
        match = _SCHEDULER.fullmatch(scheduler)
        if match is None or not 1 <= int(match["port"]) <= 65535:
            raise UsageError(
                f"--scheduler {scheduler!r} is not a Dask scheduler address: expected "
                "[tcp://]HOST:PORT, e.g. tcp://10.0.0.5:8786"
            )
    if backend == Backend.DASK:
        if importlib.util.find_spec("distributed") is None:
            raise UsageError("--backend dask needs dask.distributed: pip install 'bayesbrt[dask]'")


# what loky's leak check allows a worker to grow by before it restarts it (its default is
# 300 MB): a worker holds compiled JAX programs and memory-mapped bank entries by design,
# and each restart costs a recompile
WORKER_MEMORY_GROWTH_BYTES = 4 * 2**30
# one XLA thread per worker: the processes are the parallelism
WORKER_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false"


def _tolerate_memory_growth() -> None:
    """In a loky worker: raise loky's leak-restart threshold to WORKER_MEMORY_GROWTH_BYTES.
    loky offers no public setting; its check reads this module global after every task,
    so setting it in the worker (never in the stage's own process) is enough."""
    try:
        from joblib.externals.loky import process_executor
    except ImportError:
        return
    if isinstance(getattr(process_executor, "_MAX_MEMORY_LEAK_SIZE", None), int):
        process_executor._MAX_MEMORY_LEAK_SIZE = max(
            process_executor._MAX_MEMORY_LEAK_SIZE, WORKER_MEMORY_GROWTH_BYTES
        )


def in_worker(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` in a pool worker, watching its owner (see the module)."""
    exit_with_owner()
    _tolerate_memory_growth()
    return fn(*args, **kwargs)


@contextlib.contextmanager
def _worker_environment() -> Iterator[None]:
    """Workers started inside this inherit OWNER_ENV and, unless the user set XLA_FLAGS,
    one XLA thread each; this process's environment is restored afterwards."""
    before = os.environ.get("XLA_FLAGS")
    if before is None:
        os.environ["XLA_FLAGS"] = WORKER_XLA_FLAGS
    try:
        with owned_workers():
            yield
    finally:
        if before is None:
            os.environ.pop("XLA_FLAGS", None)


def run_in_workers(
    calls: Iterable[tuple[Callable, tuple]],
    n_jobs: int,
    backend: str = "loky",
    scheduler: str | None = None,
) -> Iterator:
    """``fn(*args)`` for each (fn, args) of ``calls`` in worker processes, results in the
    order they finish: ``n_jobs`` loky workers on this machine, or with ``backend="dask"``
    the workers of the Dask scheduler at ``scheduler`` (a local cluster of ``n_jobs``
    processes without one). Every stage's pool is this one. Each worker runs one BLAS/XLA
    thread and, on this machine, watches this process from its start
    (:func:`exit_with_owner`); all exit if it dies. UsageError where dask is asked for and
    not installed, or its scheduler cannot be reached."""
    from joblib import Parallel, delayed, parallel_config

    tasks = [delayed(in_worker)(fn, *args) for fn, args in calls]
    n_jobs = max(1, min(n_jobs, len(tasks)))  # loky starts every worker asked for at once
    if backend == Backend.DASK:
        yield from _on_dask(tasks, n_jobs, scheduler)
        return
    with (
        _worker_environment(),
        parallel_config(
            backend="loky",
            inner_max_num_threads=1,
            initializer=exit_with_owner,  # from each worker's start, before any task
        ),
    ):
        yield from Parallel(n_jobs=n_jobs, return_as="generator_unordered")(tasks)


def _on_dask(tasks: list, n_jobs: int, scheduler: str | None) -> Iterator:
    from joblib import Parallel, parallel_config

    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise UsageError(
            "--backend dask needs dask.distributed: pip install 'bayesbrt[dask]'"
        ) from None
    cluster = None
    with _worker_environment():  # a local cluster's processes exit if this one dies
        try:
            if scheduler:
                client = Client(scheduler)  # distributed.comm.timeouts.connect (30 s)
            else:
                cluster = LocalCluster(
                    n_workers=max(1, n_jobs),
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                )
                client = Client(cluster)
        except (OSError, ValueError) as err:  # TimeoutError: no scheduler there; a
            # ValueError: an address dask cannot use (check_backend refuses most before)
            where = (
                f"--scheduler {scheduler}: cannot reach it"
                if scheduler
                else ("--backend dask: cannot start a local cluster")
            )
            raise UsageError(f"{where} ({err})") from None
    try:
        with parallel_config(backend="dask"):
            yield from Parallel(n_jobs=-1, return_as="generator_unordered")(tasks)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


exit_with_owner()  # a worker starts watching as soon as it imports the package
