"""Typed errors. Core code raises these; only the CLI maps them to messages and exit codes.

Exit codes (documented in the README and docs/ingest.md):

* 0 - success (something usable was produced; rejected parts are counted in the report)
* 1 - nothing usable: every input was rejected, or a stage found no work it could do
* 2 - usage error: bad option, missing path, invalid config file
* 3 - an output could not be written (a full disk, no permission); what was complete
  before is kept. Also where only a command's summary on standard output could not be
  written (its files are complete)
* 130 - interrupted by Ctrl-C or SIGTERM (finished parts are kept; a rerun resumes)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

EXIT_OK = 0
EXIT_NOTHING_USABLE = 1
EXIT_USAGE = 2
EXIT_OUTPUT = 3
EXIT_INTERRUPTED = 130


class BayesbrtError(Exception):
    """Base class of every error the CLI turns into a message (never a traceback)."""

    exit_code: int = EXIT_NOTHING_USABLE


@dataclass
class InputError(BayesbrtError):
    """Bad input data: a file, the place in it (line, column, element id) and what is wrong."""

    path: str
    place: str
    problem: str

    def __post_init__(self) -> None:
        super().__init__(str(self))

    def __str__(self) -> str:
        where = f"{self.path}: {self.place}" if self.place else self.path
        return f"{where}: {self.problem}"


class MapError(InputError):
    """A lanelet2 map that cannot be used (or one element of it)."""


class ConfigError(BayesbrtError):
    """An invalid configuration value or file; quotes the bad value."""

    exit_code = EXIT_USAGE


class UsageError(BayesbrtError):
    """Bad command-line usage that Typer itself cannot detect (e.g. no input files found)."""

    exit_code = EXIT_USAGE


class OtherConfigError(UsageError):
    """An input made under another config than the one given (a bank folder, an ingest
    output, a replay): one wording for every such refusal, naming the input, the settings
    that differ (``section.key (X there, Y here)``, from ``config.config_differences``)
    and what to do. Exit 2, like every usage error."""

    def __init__(self, path: str | Path, made: str, differences: list[str], remedy: str) -> None:
        self.path, self.differences = str(path), list(differences)
        listed = ", ".join(self.differences[:8]) or "unknown fields"
        super().__init__(f"{path}: {made} under another config; differing: {listed}; {remedy}")


class NothingUsableError(BayesbrtError):
    """Every input was rejected; the report says why."""

    exit_code = EXIT_NOTHING_USABLE


class BankError(BayesbrtError):
    """A bank that cannot be used: missing, from another config, or corrupted."""


class ReplayError(BayesbrtError):
    """A replay input (interactions, bank, earlier replay output) that cannot be used:
    written in another schema (another config: :class:`OtherConfigError`)."""


class OutputError(BayesbrtError):
    """An output file could not be written (a full disk, no permission): names the file;
    the previous complete output is left as it was."""

    exit_code = EXIT_OUTPUT

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path, self.problem = str(path), problem
        super().__init__(f"{path}: cannot write ({problem})")
