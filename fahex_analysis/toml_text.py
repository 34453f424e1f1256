"""TOML literals for the files the tools write (calibrated and identified vehicle configs).

``tomllib`` only reads; the writers edit or build small TOML texts, and each value goes through
``toml_value`` so that what they write reads back as the same value.
"""

from __future__ import annotations

import math
import re


def toml_value(value: object) -> str:
    """A TOML literal for a number, string, bool, list or (inline) table.

    Floats as ``repr`` gives them (round-trip), NaN/∞ as TOML's ``nan``/``inf``; strings with
    backslash, quote and every non-printable character escaped.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)  # always holds a '.' or an exponent: a TOML float
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"')
        escaped = "".join(c if c.isprintable() else f"\\u{ord(c):04x}" for c in escaped)
        return f'"{escaped}"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        items = ", ".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items())
        return "{ " + items + " }"
    raise TypeError(f"no TOML literal for {value!r}")


def toml_key(key: str) -> str:
    """A bare key when TOML allows one, else a quoted one."""
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else toml_value(key)
