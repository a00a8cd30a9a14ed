"""One exception family for the whole project (STYLE.md point 10).

Every error a user can cause carries enough context to fix the input: the file, the line
(1-based, when the problem sits on one line) and what is wrong.  The CLI prints ``str(err)``
as a single line and exits non-zero; it never shows a traceback for these.
"""
from __future__ import annotations

from pathlib import Path


class RefrecError(Exception):
    """Base class of every error raised on purpose by refrec-fusion."""


class RecordingError(RefrecError):
    """Bad input in a recording folder or another input file.

    ``RecordingError(path, "timestamps go backwards", line=12)`` renders as
    ``path/to/file.csv:12: timestamps go backwards``.
    """

    def __init__(self, path: str | Path | None, problem: str, line: int | None = None):
        self.path = None if path is None else Path(path)
        self.line = line
        self.problem = problem
        where = "" if path is None else str(path)
        if line is not None:
            where += f":{line}"
        super().__init__(f"{where}: {problem}" if where else problem)


class ConfigError(RefrecError):
    """A configuration value (scenario, CLI flag, sensor.yaml value) is out of range."""


def run_main(main, prog: str) -> int:
    """The exit code of a command's ``main()`` (None counts as 0): a ``RefrecError`` becomes its
    one line, ``PROG: error: ...``, on stderr and exit code 2 (never a traceback), and so does an
    ``OSError`` (the system's: a full disk, a permission denied), Ctrl-C exit code 130.  ``refrec`` (tools/cli.py) and every ``python -m`` entry point run through it."""
    import sys

    try:
        return int(main() or 0)
    except RefrecError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # the system's refusal (a full disk, a permission, a file gone): one line too
        where = f"{err.filename}: " if err.filename else ""
        print(f"{prog}: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
