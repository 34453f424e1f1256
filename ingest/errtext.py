"""Error text from foreign libraries, made fit for a one-line message."""

from __future__ import annotations

from collections.abc import Mapping

MAX_CHARS = 300


def one_line(text: object, limit: int = MAX_CHARS) -> str:
    """The first non-blank line of ``str(text)``, at most ``limit`` characters ("…" when cut).

    Parsers quote whole message definitions or dumps in their errors; a user-facing error is
    one line naming the file and the problem (see ``fahex_analysis.errors``).
    """
    lines = [line.strip() for line in str(text).splitlines() if line.strip()]
    first = lines[0] if lines else ""
    used = 1
    if first.endswith(":") and len(lines) > 1:
        first, used = f"{first} {lines[1]}", 2  # "Could not parse:" says nothing on its own
    if len(lines) > used:
        first += " …"
    if len(first) > limit:
        first = first[: limit - 1].rstrip() + "…"
    return first


# Provenance counters (``Provenance.repairs``) that mean part of a log could not be read.
_LOSS_COUNTERS = (
    ("corrupt_chunks", "corrupt chunks skipped"),
    ("truncated_chunk", "chunk cut by the end of the file"),
    ("lost_messages", "messages lost"),
)


def lost_data_note(repairs: Mapping[str, int]) -> str:
    """What a reader could not read ("2 corrupt chunks skipped, 380 messages lost"), or ""."""
    parts: list[str] = []
    for suffix, what in _LOSS_COUNTERS:
        n = sum(v for k, v in repairs.items() if k.endswith(f".{suffix}"))
        if n:
            parts.append(f"{n} {what}" if suffix != "truncated_chunk" else what)
    return ", ".join(parts)
