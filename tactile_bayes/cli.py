"""What every command-line script of the project shares: one clear line for a user's mistake, a traceback
for a bug.

A script defines a dataclass of its arguments (a docstring under every field: tyro shows it in
``--help``) and a ``main(args)``, and ends with::

    if __name__ == "__main__":
        tactile_bayes.cli.run(main, Args, prog="python -m analysis.collect")

A script that other code calls with a command line (``analysis.evaluate.main(["--agent", ...])``)
keeps ``main(argv)`` and parses it with ``run(work, Args, prog=..., argv=argv)``.

A mistake of the user (a bad value, a wrong path, a damaged input file) is an exception that is a
:class:`UserError` (the library's ``PretrainedError`` and ``analysis.dataset.DatasetError`` are), or an
``OSError`` naming a file (not found, exists, permission denied); :func:`run` prints it as
``PROG: error: MESSAGE`` on stderr and exits with status 2. Anything else is a bug and keeps its traceback.

This module imports nothing heavy (no torch, mujoco, trimesh), so that ``--help`` of a script that imports
its heavy dependencies inside ``main`` answers at once.
"""

from __future__ import annotations

import math
import shlex
import sys
from collections.abc import Callable, Sequence
from typing import TypeVar

T = TypeVar("T")

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130

# OSErrors that mean "the path you gave is wrong", as opposed to a failing disk or a bug
_PATH_ERRORS = (FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError)


_invoked: list[str] = []  # the command line run() parsed, for command_line()


class UserError(Exception):
    """An error caused by what the user gave (an argument, a path, an input file), not by a bug.

    Raise it, or an exception class that also derives from it, with a message that says what was wrong
    and what was expected.
    """


class ArgumentError(UserError, ValueError):
    """A command-line argument with a bad value (also a ``ValueError``, for callers of ``main`` from Python)."""


def user_error_message(err: BaseException) -> str | None:
    """The one-line message for ``err`` if it is a user's mistake, else None (a bug: keep the traceback)."""
    if isinstance(err, UserError):
        return str(err) or type(err).__name__
    if isinstance(err, _PATH_ERRORS) and err.filename is not None:
        return f"{err.strerror or type(err).__name__}: {err.filename}"
    return None


def require(condition: bool, message: str) -> None:
    """Raise :class:`ArgumentError` with ``message`` unless ``condition``: for checking arguments."""
    if not condition:
        raise ArgumentError(message)


def require_noise_levels(transition_noise: float, observation_noise: float) -> None:
    """The scripts' ``--transition-noise`` (a probability in [0, 1)) and ``--observation-noise`` (a
    standard deviation >= 0), or a :class:`UserError` naming the flag."""
    require(
        math.isfinite(transition_noise) and 0.0 <= transition_noise < 1.0,
        f"--transition-noise: expected a probability in [0, 1), got {transition_noise}",
    )
    require(
        math.isfinite(observation_noise) and observation_noise >= 0.0,
        f"--observation-noise: expected a standard deviation >= 0, got {observation_noise}",
    )


def run(
    main: Callable[[T], object],
    args_type: type[T],
    *,
    prog: str | None = None,
    argv: Sequence[str] | None = None,
    description: str | None = None,
) -> object:
    """Parse ``argv`` (default ``sys.argv[1:]``) into ``args_type`` with tyro and call ``main(args)``.

    ``description`` heads ``--help`` (default: ``args_type``'s docstring). A user error (see the module
    docstring) is printed as one line on stderr and exits with status 2; Ctrl-C exits with status 130
    without a traceback; any other exception propagates unchanged.
    """
    import tyro

    argv = list(sys.argv[1:] if argv is None else argv)
    args = tyro.cli(args_type, prog=prog, args=argv, description=description)
    _invoked[:] = [*shlex.split(prog or sys.argv[0]), *argv]
    return call(main, args, prog=prog)


def command_line() -> str:
    """The full command that started this script, as one shell line, e.g. for an artefact's provenance:
    what :func:`run` parsed (``python -m analysis.collect --out d ...``), else ``sys.argv``."""
    return shlex.join(_invoked or sys.argv)


def call(main: Callable[[T], object], args: T, *, prog: str | None = None) -> object:
    """``main(args)`` with the error handling of :func:`run` (for scripts that parse their own arguments)."""
    name = prog or (sys.argv[0] if sys.argv and sys.argv[0] else "tactile-bayes")
    try:
        return main(args)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        raise SystemExit(EXIT_INTERRUPTED) from None
    except Exception as err:
        message = user_error_message(err)
        if message is None:
            raise
        print(f"{name}: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR) from None


__all__ = [
    "UserError",
    "ArgumentError",
    "user_error_message",
    "require",
    "run",
    "call",
    "command_line",
    "EXIT_USER_ERROR",
]
