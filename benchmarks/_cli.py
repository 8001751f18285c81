"""What every benchmark's command line shares.

* Output paths are checked when the arguments are parsed, before any work:
  :func:`output_file` (``--json PATH``, ``--html PATH``) and :func:`output_directory`
  (``--plots DIR``), as argparse types; their folders are made then.
* A usage error is one line on stderr, ``<prog>: error: <what>``, and exit code 2
  (:class:`Parser`); so is an error of the library during the work (:func:`run_main`).
* Each output is written on its own (:func:`write_outputs`): one that fails does not
  prevent the others; the failures are one line each and the exit code is 2.

It imports neither ``hqp`` nor ``coop`` at its top: their import takes seconds, and a bad
output path is refused before it (:func:`check_outputs`).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

USAGE_ERROR = 2
"""Exit code of a bad argument, an unwritable output or an error of the library."""

INTERRUPTED = 130
"""Exit code of a run stopped by Ctrl-C (128 + SIGINT)."""


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line: ``<prog>: error: <message>``."""

    def error(self, message: str) -> NoReturn:
        """Print ``message`` as one line and exit with :data:`USAGE_ERROR`."""
        self.exit(USAGE_ERROR, f"{self.prog}: error: {message}\n")


def _directory_problem(directory: Path) -> str | None:
    """Why files cannot be written in ``directory``, or ``None``; it is made if missing.

    Tried, not guessed from permission bits (which say yes to root even on ``/proc``): the
    folder is made, then a temporary file created and removed in it.
    """
    if directory.exists() and not directory.is_dir():
        return f"{directory} is not a directory"
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as error:
        return f"cannot write in {directory}: {error.strerror or error}"
    return None


def output_file(text: str) -> Path:
    """``--json PATH`` / ``--html PATH``: a file that can be written (its folder made if missing).

    Raises:
        argparse.ArgumentTypeError: The path is empty, a directory, not writable, or its
            folder cannot be made.
    """
    if not text:
        raise argparse.ArgumentTypeError("an empty path")
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a directory, not a file")
    problem = _directory_problem(path.parent)
    if problem is None and path.exists():
        try:
            with path.open("a"):
                pass
        except OSError as error:
            problem = f"cannot write {path}: {error.strerror or error}"
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return path


def output_directory(text: str) -> Path:
    """``--plots DIR``: a directory files can be written in (made if missing).

    Raises:
        argparse.ArgumentTypeError: The path is empty, a file, or not writable.
    """
    if not text:
        raise argparse.ArgumentTypeError("an empty path")
    problem = _directory_problem(Path(text))
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return Path(text)


def check_outputs(
    prog: str,
    argv: Sequence[str],
    files: Sequence[str] = ("--json",),
    directories: Sequence[str] = (),
) -> None:
    """Check the output options of ``argv`` alone, before the rest is parsed or imported.

    Args:
        prog: The program's name, for the error line.
        argv: The command line (the other options are left to the full parser).
        files: Options that name an output file (:func:`output_file`).
        directories: Options that name an output directory (:func:`output_directory`).

    Raises:
        SystemExit: Code :data:`USAGE_ERROR` after a one-line error naming the option.
    """
    parser = Parser(prog=prog, add_help=False)
    for option in files:
        parser.add_argument(option, type=output_file)
    for option in directories:
        parser.add_argument(option, type=output_directory)
    parser.parse_known_args(argv)


def write_text(path: Path, text: str) -> str:
    """Write ``text`` to ``path`` (its folder made), and say so."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return f"wrote {path}"


def write_outputs(prog: str, writers: Sequence[tuple[str, Callable[[], str]]]) -> bool:
    """Run each writer on its own; print what it says, or its failure as one line.

    Args:
        prog: The program's name, for the error lines.
        writers: ``(what, write)`` pairs: ``write()`` writes one output and returns a line
            saying so.

    Returns:
        Whether every output was written.
    """
    written = True
    for what, write in writers:
        try:
            print(write())
        except Exception as error:  # noqa: BLE001 - one output's failure must not stop the rest
            print(f"{prog}: error: could not write {what}: {error}", file=sys.stderr)
            written = False
    return written


def run_main(prog: str, main: Callable[[Sequence[str]], object], argv: Sequence[str]) -> int:
    """``main(argv)`` as a program: its exit code, an error of the library as one line.

    Returns:
        0; :data:`USAGE_ERROR` after a one-line error (a :class:`coop.CoopError`, an
        :class:`hqp.HQPError` or an ``OSError``); :data:`INTERRUPTED` after Ctrl-C. A
        ``SystemExit`` of ``main`` (a usage error, an unwritten output) passes through.
    """
    try:
        main(argv)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return INTERRUPTED
    except Exception as error:
        if not isinstance(error, _library_errors()):
            raise
        print(f"{prog}: error: {type(error).__name__}: {error}", file=sys.stderr)
        return USAGE_ERROR
    return 0


def _library_errors() -> tuple[type[BaseException], ...]:
    """``OSError`` and the library's base errors, of the packages imported so far."""
    errors: list[type[BaseException]] = [OSError]
    if "hqp" in sys.modules:
        errors.append(sys.modules["hqp"].HQPError)
    if "coop.exceptions" in sys.modules:
        errors.append(sys.modules["coop.exceptions"].CoopError)
    return tuple(errors)
