"""Running a command line: ``mybot VERB`` and the study scripts report a user error as one line.

A command's ``run(args)`` raises ValueError (json.JSONDecodeError included) or
FileNotFoundError for what the user got wrong, and imports what an optional extra installs
where it needs it, so that a missing one raises ModuleNotFoundError; :func:`run_command`
prints ``PROG: error: MESSAGE`` (for a missing module, the extra of pyproject.toml that
installs it, :data:`EXTRAS`) and exits with status 2, as argparse does for a bad option.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

EXTRAS: dict[str, str] = {
    "stable_baselines3": "rl",
    "torch": "rl",
    "tensorboard": "rl",
    "optuna": "tune",
    "cmaes": "tune",
    "sqlalchemy": "tune",
    "ray": "cluster",
    "minari": "minari",
    "h5py": "minari",
    "rl_zoo3": "zoo",
}
"""The optional top-level modules, each with the extra of pyproject.toml that installs it."""

Run = Callable[[argparse.Namespace], int | None]


class CommandError(SystemExit):
    """Exit status 2 after a one-line error; ``str()`` of it is that line."""

    def __init__(self, line: str) -> None:
        super().__init__(2)
        self.line = line

    def __str__(self) -> str:
        return self.line


def missing_extra(error: BaseException | None) -> str | None:
    """The extra that installs the module whose absence raised ``error`` (a
    ModuleNotFoundError, or an ImportError raised from one); None for any other error."""
    while error is not None:
        if isinstance(error, ModuleNotFoundError):
            extra = EXTRAS.get((error.name or "").partition(".")[0])
            if extra is not None:
                return extra
        error = error.__cause__
    return None


def run_command(prog: str, run: Run, args: argparse.Namespace) -> int:
    """The exit status of ``run(args)``: 0 for None, 130 after Ctrl-C (``interrupted`` on
    stderr).

    Raises
    ------
    CommandError
        After printing ``PROG: error: MESSAGE`` on stderr, for a ValueError, a
        FileNotFoundError or a missing module of :data:`EXTRAS` raised by ``run``.
    """
    try:
        return int(run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except ImportError as error:
        if (extra := missing_extra(error)) is None:
            raise
        fail(prog, f"needs the [{extra}] extra: pip install 'mybot-arm[{extra}]'", error)
    except FileNotFoundError as error:  # an open() of a missing file: its name, no "[Errno 2]"
        message = str(error) if error.filename is None else f"{error.strerror}: {error.filename}"
        fail(prog, message, error)
    except ValueError as error:
        fail(prog, str(error), error)


def fail(prog: str, message: str, cause: BaseException) -> NoReturn:
    """Print ``PROG: error: MESSAGE`` (on one line) on stderr and raise :class:`CommandError`."""
    line = f"{prog}: error: {' '.join(message.splitlines())}"
    print(line, file=sys.stderr)
    raise CommandError(line) from cause


def study_main(
    prog: str,
    description: str | None,
    add_arguments: Callable[[argparse.ArgumentParser], None],
    run: Run,
    argv: Sequence[str] | None,
) -> int:
    """Parse ``argv`` with the options of ``add_arguments`` and run ``run`` (:func:`run_command`):
    the ``main`` of the study script ``PROG``."""
    parser = argparse.ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_arguments(parser)
    return run_command(prog, run, parser.parse_args(argv))
