"""Capture what third-party parsers print, at the file-descriptor level.

pymavlink's C indexer writes "bad header …" lines straight to fd 2, and its Python side and pyulog
print to ``sys.stdout``/``sys.stderr``; those lines quote log bytes. Ingest captures them all and
records them as counted warnings instead of letting them reach the terminal raw.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator

# A flood of diagnostics from a damaged log is kept to this many bytes.
_KEEP_BYTES = 64 * 1024


class Captured:
    """The text a block printed (filled in when the block ends)."""

    def __init__(self) -> None:
        self.text = ""

    def lines(self) -> list[str]:
        """The non-blank lines printed."""
        return [line for line in self.text.splitlines() if line.strip()]


@contextlib.contextmanager
def captured_output() -> Iterator[Captured]:
    """Redirect fds 1 and 2 (and ``sys.stdout``/``sys.stderr``) into a temporary file."""
    result = Captured()
    sys.stdout.flush()
    sys.stderr.flush()
    with (
        tempfile.TemporaryFile(mode="w+b") as sink,
        open(sink.fileno(), "w", encoding="utf-8", errors="replace", closefd=False) as text_sink,
    ):
        saved = [os.dup(1), os.dup(2)]
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            with contextlib.redirect_stdout(text_sink), contextlib.redirect_stderr(text_sink):
                yield result
        finally:
            text_sink.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            result.text = sink.read(_KEEP_BYTES).decode("utf-8", errors="replace")
