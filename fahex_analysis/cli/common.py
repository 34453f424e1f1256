"""What every fahex command shares: one-line errors with exit code 2, --debug tracebacks."""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Callable, Sequence

from fahex_analysis.errors import FahexError

EXIT_USER_ERROR = 2


def run_command(
    prog: str,
    parser: argparse.ArgumentParser,
    body: Callable[[argparse.Namespace], int],
    argv: Sequence[str] | None,
) -> int:
    """Parse ``argv`` and run ``body``; user errors become ``prog: message`` and exit code 2."""
    args = parser.parse_args(argv)
    try:
        return body(args)
    except FahexError as exc:
        if getattr(args, "debug", False):
            traceback.print_exc()
        print(f"{prog}: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
