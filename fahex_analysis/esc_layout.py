"""The esc table's two layouts and the one pair of functions that converts between them.

The ``esc`` table (``flightlog.TABLE_COLUMNS``) is *long*: one row per (stamp, rotor), rotor
1..6. What produces or consumes it per stamp is *wide*, one column per rotor: the simulator's
(T, 6) logs, the EscTelemetry/EscStatus messages, replay's measured rotor speeds, the figures.
Every change of layout goes through :func:`esc_long` (wide → long) or :func:`esc_wide`
(long → wide); nothing else reshapes, tiles or pivots ESC data (docs/control.md#esc-layout).
A reader whose messages carry another set of ESCs (MAVLink's ESC_TELEMETRY_1_TO_4 and _5_TO_8,
a ULog's ``esc[0..7]`` up to ``esc_count``) names the rotors and the cells that are samples to
:func:`esc_long`, and puts the long rows of several message kinds in the table's row order with
:func:`esc_sorted` (a row operation, not a change of layout).

The gap rule of :func:`esc_wide`: one row exactly at each distinct finite stamp that has a row
of a rotor 1..6, sorted; a rotor without a row at that stamp is NaN (so is a NaN sample); on a
repeated (stamp, rotor) the last row in table order wins; rotor numbers outside 1..6 are not ESCs
of the vehicle and are left out. No filling: a consumer that needs one names it — replay holds
each rotor's latest sample (:func:`hold_per_rotor`); the figures draw gaps as gaps.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

N_ESC_ROTORS = 6  # rotors of the hexarotor, numbered 1..6 in the esc table

FloatArray = npt.NDArray[np.float64]


def esc_long(
    t: npt.ArrayLike,
    blocks: Mapping[str, npt.ArrayLike],
    *,
    rotors: Sequence[int] | None = None,
    present: npt.ArrayLike | None = None,
) -> dict[str, npt.NDArray[np.generic]]:
    """Long-form esc columns ``t``, ``rotor``, then ``blocks``' names, from per-stamp blocks.

    ``t`` (T,) stamps (any unit and dtype, kept); each block (T, k), the rotor ``rotors[j]`` in
    column j (dtype kept). ``rotors`` defaults to 1..6; a message of four ESCs names its four.
    ``present`` (T, k) bool, default all: the cells that are samples — a rotor a message does not
    report (beyond its ESC count) gets no row, as the long form has no row for a missing sample.
    Rows come stamp by stamp, within a stamp in the order of ``rotors``: (T·k,) columns, fewer
    without the cells ``present`` leaves out.
    """
    stamps = np.asarray(t)
    if stamps.ndim != 1:
        raise ValueError(f"esc stamps must be 1-D, got shape {stamps.shape}")
    numbers = np.arange(1, N_ESC_ROTORS + 1) if rotors is None else np.asarray(rotors)
    numbers = numbers.astype(np.int64)
    shape = (len(stamps), len(numbers))
    keep: npt.NDArray[np.bool_] | None = None
    if present is not None:
        keep = np.broadcast_to(np.asarray(present, dtype=np.bool_), shape).reshape(-1)
    out: dict[str, npt.NDArray[np.generic]] = {
        "t": np.repeat(stamps, len(numbers)),
        "rotor": np.tile(numbers, len(stamps)),
    }
    for name, block in blocks.items():
        values = np.asarray(block)
        if values.shape != shape:
            raise ValueError(f"esc block {name!r} must be {shape}, got {values.shape}")
        out[name] = values.reshape(-1)
    if keep is not None and not keep.all():
        out = {name: column[keep] for name, column in out.items()}
    return out


def esc_sorted(*parts: Mapping[str, npt.ArrayLike]) -> dict[str, npt.NDArray[np.generic]]:
    """The long esc columns of ``parts`` (the same names in each) as one table in row order.

    The order of the long table: by stamp ``t``, then rotor; rows of an equal (stamp, rotor)
    keep their order (the parts in turn, rows within one), so that :func:`esc_wide`'s "last
    row wins" picks the sample that came last. What each part holds is not changed.
    """
    if not parts:
        raise ValueError("esc_sorted needs at least one part")
    names = list(parts[0])
    if "t" not in names or "rotor" not in names:
        raise ValueError(f"esc columns need 't' and 'rotor', got {', '.join(names)}")
    for part in parts[1:]:
        if list(part) != names:
            raise ValueError(f"esc parts disagree on their columns: {list(part)} vs {names}")
    joined = {name: np.concatenate([np.asarray(p[name]) for p in parts]) for name in names}
    # Two stable sorts: by rotor, then by stamp (a stable lexicographic order).
    order = np.argsort(joined["rotor"], kind="stable")
    order = order[np.argsort(joined["t"][order], kind="stable")]
    return {name: column[order] for name, column in joined.items()}


def esc_wide(
    t: npt.ArrayLike, rotor: npt.ArrayLike, values: Mapping[str, npt.ArrayLike]
) -> tuple[npt.NDArray[np.generic], dict[str, FloatArray]]:
    """Per-stamp blocks from long-form esc columns, by the module's gap rule.

    ``t`` (N,) stamps (unit and dtype kept), ``rotor`` (N,) numbers 1..6, each of ``values``
    (N,). Returns the distinct stamps (M,) sorted, and per name a float64 block (M, 6), NaN where
    a rotor has no sample at a stamp.
    """
    stamps = np.asarray(t)
    rotors = np.asarray(rotor, dtype=np.float64)
    regular = _regular_stamps(stamps, rotors)
    if regular is not None:  # the rule's result when nothing is missing or repeated: a reshape
        return regular, {
            name: np.asarray(column, dtype=np.float64).reshape(-1, N_ESC_ROTORS)
            for name, column in values.items()
        }
    keep = (rotors >= 1) & (rotors <= N_ESC_ROTORS) & (rotors == np.floor(rotors))
    if stamps.dtype.kind == "f":
        keep &= np.isfinite(stamps)
    rows = np.flatnonzero(keep)
    unique, inverse = np.unique(stamps[rows], return_inverse=True)
    cell = inverse.reshape(-1) * N_ESC_ROTORS + (rotors[rows].astype(np.int64) - 1)
    # The last row of a repeated cell wins: its first occurrence in reversed order.
    _, first_from_end = np.unique(cell[::-1], return_index=True)
    last = len(cell) - 1 - first_from_end
    blocks: dict[str, FloatArray] = {}
    for name, column in values.items():
        flat = np.full(len(unique) * N_ESC_ROTORS, np.nan, dtype=np.float64)
        flat[cell[last]] = np.asarray(column, dtype=np.float64)[rows[last]]
        blocks[name] = flat.reshape(len(unique), N_ESC_ROTORS)
    return unique, blocks


def _regular_stamps(
    stamps: npt.NDArray[np.generic], rotors: FloatArray
) -> npt.NDArray[np.generic] | None:
    """The stamps (M,) when the rows are rotors 1..6 once per stamp, stamps strictly increasing
    (what the messages and the simulator give); else None. ~30x faster than the general path."""
    n = len(stamps)
    if n == 0 or n % N_ESC_ROTORS or stamps.ndim != 1:
        return None
    if not (rotors.reshape(-1, N_ESC_ROTORS) == np.arange(1, N_ESC_ROTORS + 1)).all():
        return None
    grid = stamps.reshape(-1, N_ESC_ROTORS)
    first = grid[:, 0]
    if not ((grid == first[:, None]).all() and (np.diff(first) > 0).all()):
        return None
    return first.copy()


def hold_per_rotor(block: npt.ArrayLike) -> FloatArray:
    """Each rotor's latest sample held over its NaN gaps; leading gaps take its first sample.

    ``block`` (M, 6) float, rows in time order. A rotor that is NaN throughout stays NaN. This is
    replay's reading of a gap: the controller keeps using the speed it last received.
    """
    held = np.array(block, dtype=np.float64)
    gaps = np.isnan(held)
    if held.shape[0] == 0 or not gaps.any():
        return held
    rows = np.arange(held.shape[0])[:, None]
    seen = np.where(gaps, -1, rows)
    latest = np.maximum.accumulate(seen, axis=0)
    first = np.argmax(~gaps, axis=0)  # first sampled row per rotor (0 if none)
    source = np.where(latest >= 0, latest, first[None, :])
    return np.take_along_axis(held, source, axis=0)
