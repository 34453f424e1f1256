"""A small progress bar on stderr (no dependency): redraws in place on a terminal, prints a few
plain lines otherwise (CI logs), silent when disabled."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Progress over ``total`` units of work, labelled ``label``."""

    def __init__(
        self, total: float, label: str, *, enabled: bool = True, stream: TextIO | None = None
    ) -> None:
        self.total = max(float(total), 1e-12)
        self.label = label
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0.0
        self.start = time.monotonic()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_decile = -1

    def advance(self, amount: float = 1.0) -> None:
        """Add ``amount`` finished units and redraw."""
        self.done = min(self.total, self.done + amount)
        self._draw()

    def _count(self) -> str:
        return f"{self.done:g}/{self.total:g}"

    def _draw(self) -> None:
        if not self.enabled:
            return
        frac = self.done / self.total
        elapsed = time.monotonic() - self.start
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        if self._tty:
            width = 30
            bar = "#" * int(width * frac) + "-" * (width - int(width * frac))
            self.stream.write(
                f"\r{self.label} [{bar}] {self._count()} {100 * frac:5.1f} % eta {eta:5.0f} s"
            )
            if frac >= 1.0:
                self.stream.write("\n")
            self.stream.flush()
            return
        decile = int(10 * frac)
        if decile != self._last_decile:
            self._last_decile = decile
            self.stream.write(
                f"{self.label}: {100 * frac:.0f} % ({self._count()}, {elapsed:.0f} s)\n"
            )
            self.stream.flush()
