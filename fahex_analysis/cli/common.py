"""What every fahex command shares: one-line errors with exit code 2, --debug tracebacks.

An exception that is not a FahexError is a bug of the project, not a problem of the input: it is
shown as one distinct ``internal error`` line (exit code 3) asking for a report, and with
``--debug`` it propagates with its traceback.

Text that quotes a log (topic names, metadata, file names, reader messages) goes through
``printable`` before it reaches the terminal, so a log cannot move the cursor, retitle the
terminal or start a new line; outputs named after a log go through ``output_path``.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
import unicodedata
from collections.abc import Callable, Sequence
from pathlib import Path

from fahex_analysis.errors import ConfigError, FahexError

EXIT_USER_ERROR = 2
EXIT_INTERNAL_ERROR = 3
# Bidirectional overrides and isolates reorder what follows them on screen ("Trojan source").
_BIDI = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")
# Leaves room for the ``.<name>.tmp-<pid>-<random>`` staging names beside an output (NAME_MAX 255).
_MAX_NAME_BYTES = 200


def _escape(char: str) -> str:
    if char in _BIDI or unicodedata.category(char) in ("Cc", "Zl", "Zp"):
        return char.encode("unicode_escape").decode("ascii")
    return char


def printable(text: str) -> str:
    """``text`` with control characters (ESC, CR, LF, C1, bidi overrides …) shown as ``\\x1b``…"""
    if text.isprintable():  # the common case, and isprintable is C-fast
        return text
    return "".join(_escape(c) for c in text)


def output_path(root: Path, name: str) -> Path:
    """``root / name`` for an output named after a log, refused unless it stays inside ``root``.

    ``name`` must be one plain file name (no ``/``, ``..``, NUL, at most 200 bytes) and the
    result must resolve inside ``root`` (a symbolic link out of it is refused too).
    """
    shown = repr(name[:60]) + ("…" if len(name) > 60 else "")
    if (
        name in ("", ".", "..")
        or "/" in name
        or "\\" in name
        or "\0" in name
        or len(name.encode("utf-8", "surrogateescape")) > _MAX_NAME_BYTES
    ):
        raise ConfigError(f"{shown} is not a plain file name to write inside {root}")
    target = root / name
    base = root.resolve()
    if target.resolve().parent != base:
        raise ConfigError(f"{target} resolves outside {root}; not written")
    return target


def add_log_options(parser: argparse.ArgumentParser) -> None:
    """``--topic-map``, ``--no-cache`` and ``--cache-dir``: how every command reads raw logs."""
    parser.add_argument(
        "--topic-map",
        type=Path,
        metavar="FILE",
        help="TOML file with a [topics] table renaming the default topics (not applied to saved "
        "FlightLog folders)",
    )
    parser.add_argument(
        "--no-cache",
        action="store_true",
        help="re-ingest every log; ignore and do not fill the cache",
    )
    parser.add_argument(
        "--cache-dir",
        type=Path,
        metavar="DIR",
        help="ingest cache folder (default $XDG_CACHE_HOME/fahex-analysis/ingest or ~/.cache/…)",
    )


def internal_error(prog: str, exc: BaseException) -> str:
    """The one line shown for an unexpected exception (a bug), instead of its traceback."""
    text = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
    what = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return (
        f"{prog}: internal error ({printable(what)}); please report it; "
        "rerun with --debug for the traceback"
    )


def pipe_closed() -> int:
    """Exit code for a reader that went away (``fahex-… | head``): quiet, as a shell tool is.

    Both streams are pointed at /dev/null so that the interpreter's final flush does not fail
    too (either may be the broken one: progress goes to stderr, often piped with ``2>&1``).
    """
    devnull = os.open(os.devnull, os.O_WRONLY)
    for stream in (sys.stdout, sys.stderr):
        os.dup2(devnull, stream.fileno())
    return 141  # 128 + SIGPIPE, what a shell reports for a command cut off by a pipe


def run_command(
    prog: str,
    parser: argparse.ArgumentParser,
    body: Callable[[argparse.Namespace], int],
    argv: Sequence[str] | None,
) -> int:
    """Parse ``argv`` and run ``body``; user errors become ``prog: message`` and exit code 2.

    Any other exception is a bug: one ``internal error`` line and exit code 3, or with
    ``--debug`` the exception itself, traceback and all.
    """
    args = parser.parse_args(argv)
    try:
        return body(args)
    except FahexError as exc:
        if getattr(args, "debug", False):
            traceback.print_exc()
        print(f"{prog}: {printable(str(exc))}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return pipe_closed()
    except Exception as exc:  # a bug, not bad input: said so, traceback with --debug
        if getattr(args, "debug", False):
            raise
        print(internal_error(prog, exc), file=sys.stderr)
        return EXIT_INTERNAL_ERROR
