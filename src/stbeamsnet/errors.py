"""The errors a user can cause, and the one-line exit every stage gives them.

Anything else raised in a stage is a bug and keeps its traceback.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path


class Error(Exception):
    """A problem with what the user gave: configuration, raw logs or a stage's inputs; str() is one line."""


class ConfigError(Error):
    """A configuration value is unknown, missing, of the wrong type or out of range."""


class InputError(Error):
    """A stage's input file is missing or was written by an older stage; the message says what to rerun."""


class RawLogError(Error):
    """A raw log is missing, malformed or faulty; str() is '<path>: [line <L>: | lines <A>-<B>: ]<problem>'."""

    def __init__(self, path: Path | str, problem: str, line: int | tuple[int, int] | None = None):
        if isinstance(line, tuple) and line[0] == line[1]:
            line = line[0]
        self.path, self.line = Path(path), line
        self.problem = " ".join(str(problem).split())  # one line, whatever the cause text held
        if isinstance(line, tuple):
            where = f"{path}: lines {line[0]}-{line[1]}: "
        else:
            where = f"{path}: line {line}: " if line is not None else f"{path}: "
        super().__init__(where + self.problem)


def one_line_errors(stage):
    """Wrap a stage main: a project Error prints one line and exits with status 2."""

    @functools.wraps(stage)
    def run(*args, **kwargs):
        try:
            return stage(*args, **kwargs)
        except Error as err:
            print(f"error: {err}", file=sys.stderr)
            sys.exit(2)

    return run
