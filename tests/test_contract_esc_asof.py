"""Issue 10 §3: the ESC table changes layout through one pair of functions; one as-of rule.

- ``fahex_analysis.esc_layout``: ``esc_long`` / ``esc_wide`` and their gap rule
  (docs/control.md#esc-layout), used by the simulator, the ROS message readers and writer,
  replay and the figures;
- ``fahex_analysis.asof``: replay and metrics pick the same sample for the same stamp
  (docs/metrics.md#asof), at equal stamps, 1 ns either side and float-rounded seconds.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.asof import ASOF_TOL_S, asof_index
from fahex_analysis.esc_layout import esc_long, esc_wide, hold_per_rotor
from fahex_analysis.flightlog import CONTROLLER_COLUMNS, TABLE_COLUMNS, FlightLog
from fahex_analysis.logformat.tables import esc_from_esc_telemetry, fields_from_table
from fahex_analysis.metrics.signals import error_signals
from fahex_analysis.replay.inputs import LogSamples, logged_reference
from fahex_analysis.replay.inputs import esc_wide as replay_esc_wide

ROOT = Path(__file__).resolve().parents[1]

# Controller ticks [s]: the second is the float-rounded 0.1 + 0.2 (= 0.30000000000000004).
TICKS = np.array([0.1, 0.1 + 0.2, 1.0, 2.0, 3.0])
# Query stamps and the tick each must use: float-rounded equal, exactly equal, 1 ns after a
# tick, 1 ns before a tick (the previous one is in use), 1 ns before the last (no look-ahead).
QUERIES = np.array([0.3, 1.0, 1.0 + 1e-9, 2.0 - 1e-9, 2.0 + 1e-9, 3.0 - 1e-9, 3.0])
EXPECTED_ROWS = np.array([1, 2, 2, 2, 3, 3, 4])


def _controller(t: np.ndarray) -> pd.DataFrame:
    """A controller table whose p_ref_x is the row number (what an as-of pick reveals)."""
    n = len(t)
    data: dict[str, object] = {c: np.zeros(n) for c in CONTROLLER_COLUMNS}
    data.update(t=t, controller="indi", rate_hz=500.0, saturated=np.zeros(n, dtype=bool))
    data["p_ref_x"] = np.arange(n, dtype=np.float64)
    data["q_ref_w"] = np.ones(n)
    return pd.DataFrame(data)[CONTROLLER_COLUMNS]


def _pose(t: np.ndarray) -> pd.DataFrame:
    zeros = np.zeros(len(t))
    return pd.DataFrame(
        {
            "t": t,
            "x": zeros,
            "y": zeros,
            "z": zeros,
            "qw": zeros + 1,
            "qx": zeros,
            "qy": zeros,
            "qz": zeros,
        }
    )


def _replayable_log(controller_t: np.ndarray, pose_t: np.ndarray) -> FlightLog:
    """A log with every table replay reads, samples on a 1 ms grid from 0 to 3.5 s."""
    t = np.arange(0, 3501) / 1000.0
    ones = np.ones(len(t))
    tables = {
        "pose": _pose(pose_t),
        "state": pd.DataFrame(
            {c: (ones if c in ("t", "qw") else 0 * ones) for c in TABLE_COLUMNS["state"]}
        ),
        "imu": pd.DataFrame({c: 0 * ones for c in TABLE_COLUMNS["imu"]}),
        "setpoint": pd.DataFrame(
            {c: (ones if c == "qw" else 0 * ones) for c in TABLE_COLUMNS["setpoint"]}
        ),
        "esc": pd.DataFrame(esc_long(t, {"speed": np.full((len(t), 6), 400.0)})),
        "controller": _controller(controller_t),
    }
    for name in ("state", "imu", "setpoint"):
        tables[name]["t"] = t
    return FlightLog(tables=tables)


# ---------------------------------------------------------------------------------- as-of


def test_asof_rule_at_equal_rounded_and_one_ns_stamps() -> None:
    assert ASOF_TOL_S < 1e-9  # a sample 1 ns after t is never in use
    np.testing.assert_array_equal(asof_index(TICKS, QUERIES), EXPECTED_ROWS)
    assert int(asof_index(TICKS, 0.1 - 1e-9)) == -1  # before the first sample: none


def test_replay_and_metrics_pick_the_same_row() -> None:
    """The same stamps through replay's and the metrics' own code: the same controller row."""
    log = _replayable_log(TICKS, QUERIES)
    samples = LogSamples.from_flightlog(log)
    reference = logged_reference(samples, QUERIES)
    assert reference is not None
    replay_rows = reference.p_ref[:, 0]
    signals = error_signals(log)
    metrics_rows = signals.ex  # e_p = p_ref − p with p = 0: the row number picked
    np.testing.assert_array_equal(replay_rows, EXPECTED_ROWS)
    np.testing.assert_array_equal(metrics_rows, EXPECTED_ROWS)


def test_replay_input_groups_use_the_same_rule() -> None:
    log = _replayable_log(TICKS, QUERIES)
    samples = LogSamples.from_flightlog(log)
    _, index = samples.state.at(QUERIES)
    np.testing.assert_array_equal(index, asof_index(samples.state.t, QUERIES))
    # 2.0 + 1e-9 s is 1 ns after the 2000 ms sample: that one, not the 2001 ms one.
    assert samples.state.t[index[4]] == 2.0


# ---------------------------------------------------------------------------------- ESC layout


def test_long_and_wide_round_trip() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(5) * 0.002
    speed = rng.uniform(300, 500, (5, 6))
    long = esc_long(t, {"speed": speed})
    assert list(long) == ["t", "rotor", "speed"]
    np.testing.assert_array_equal(long["rotor"][:7], [1, 2, 3, 4, 5, 6, 1])
    stamps, blocks = esc_wide(long["t"], long["rotor"], {"speed": long["speed"]})
    np.testing.assert_array_equal(stamps, t)
    np.testing.assert_array_equal(blocks["speed"], speed)
    with pytest.raises(ValueError, match="must be"):
        esc_long(t, {"speed": speed[:, :5]})


def test_wide_gap_rule() -> None:
    """Rows at the stamps present (sorted), NaN for a missing rotor, last repeated row wins,
    rotors outside 1..6 and NaN stamps left out."""
    t = np.array([0.2, 0.1, 0.1, 0.1, 0.2, 0.3, np.nan])
    rotor = np.array([1, 1, 2, 2, 6, 7, 3])
    speed = np.array([10.0, 1.0, 2.0, 3.0, 60.0, 70.0, 30.0])
    stamps, blocks = esc_wide(t, rotor, {"speed": speed})
    np.testing.assert_array_equal(stamps, [0.1, 0.2])  # 0.3 s holds only rotor 7
    nan = np.nan
    expected = [[1.0, 3.0, nan, nan, nan, nan], [10.0, nan, nan, nan, nan, 60.0]]
    np.testing.assert_array_equal(blocks["speed"], expected)
    held = hold_per_rotor(blocks["speed"])
    np.testing.assert_array_equal(held[:, 0], [1.0, 10.0])
    np.testing.assert_array_equal(held[:, 1], [3.0, 3.0])  # a gap: the latest sample held
    np.testing.assert_array_equal(held[:, 5], [60.0, 60.0])  # leading gap: first sample
    assert np.isnan(held[:, 2]).all()  # never sampled: stays NaN
    assert hold_per_rotor(np.zeros((0, 6))).shape == (0, 6)


def test_replay_esc_equals_the_old_pivot_on_an_irregular_table() -> None:
    """The removed pivot_table + ffill/bfill fallback, on a table with missing rotor rows."""
    rng = np.random.default_rng(7)
    t = np.arange(40) * 0.004
    long = pd.DataFrame(esc_long(t, {"speed": rng.uniform(300, 500, (40, 6))}))
    long = long.drop(index=rng.choice(len(long), 50, replace=False)).sample(
        frac=1.0, random_state=1
    )
    log = FlightLog(tables={"esc": long})
    old = long.pivot_table(index="t", columns="rotor", values="speed", aggfunc="last")
    old = old.reindex(columns=range(1, 7)).sort_index().ffill().bfill()
    new = replay_esc_wide(log)
    np.testing.assert_array_equal(new.t, old.index.to_numpy())
    np.testing.assert_array_equal(new.values, old.to_numpy())


def test_writer_and_reader_use_the_one_layout() -> None:
    """Table → EscTelemetry fields → table: the same rows, a missing rotor written as NaN."""
    t_ns = np.array([1_000, 1_000, 2_000, 2_000, 2_000, 2_000, 2_000, 2_000], dtype=np.int64)
    rotor = np.array([1, 3, 1, 2, 3, 4, 5, 6])
    df = pd.DataFrame({"t": t_ns / 1e9, "rotor": rotor, "speed": 400.0 + rotor,
                       "voltage": 16.0, "current": 2.0, "temperature": 35.0})  # fmt: skip
    fields, stamps = fields_from_table("esc", df, t_ns)
    np.testing.assert_array_equal(stamps, [1_000, 2_000])
    assert fields["rpm"].shape == (2, 6) and fields["rpm"].dtype == np.float32
    assert np.isnan(fields["rpm"][0, [1, 3, 4, 5]]).all()
    back = esc_from_esc_telemetry(fields, stamps, "esc")
    assert len(back) == 12
    np.testing.assert_array_equal(back["rotor"], np.tile(np.arange(1, 7), 2))
    np.testing.assert_allclose(
        back["speed"][[0, 2, 6, 11]], [401.0, 403.0, 401.0, 406.0], rtol=1e-6
    )


# Every way the code has had of changing the ESC layout; only esc_layout.py may hold one.
# (The last: the ULog reader's rotor column built per ESC slot before esc_long took it.)
_LAYOUT_CHANGES = re.compile(
    r"pivot_table\(|np\.tile\(np\.arange\(1, N_ROTORS|np\.repeat\([^)]*N_ROTORS\)"
    r"|reshape\(-1, N_ROTORS\)|values\[inverse, rotor|\"rotor\": np\.full\("
)


# Layout changes not yet moved onto esc_layout: none (the tlog writer's ESC_TELEMETRY pivot
# and the ULog/MAVLink readers' hand-built rows went last). A new one anywhere fails the test.
KNOWN_REMAINING: dict[str, int] = {}


def test_no_other_module_changes_the_esc_layout() -> None:
    offenders: list[str] = []
    remaining: dict[str, int] = {}
    for folder in ("fahex_analysis", "ingest", "replay", "metrics", "report"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path.name == "esc_layout.py":
                continue
            for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                if _LAYOUT_CHANGES.search(line):
                    where = path.relative_to(ROOT).as_posix()
                    if where in KNOWN_REMAINING:
                        remaining[where] = remaining.get(where, 0) + 1
                    else:
                        offenders.append(f"{where}:{number}: {line.strip()}")
    assert offenders == []
    assert remaining == KNOWN_REMAINING


def test_figures_rotor_speeds_equal_the_old_pivot_with_gaps() -> None:
    """Figures: a row per ESC stamp, NaN (a drawn gap) where a rotor lacks a sample."""
    from fahex_analysis.report.figures import run_series_from_flightlog

    log = _replayable_log(TICKS, QUERIES)
    rng = np.random.default_rng(11)
    esc = log.tables["esc"]
    esc["speed"] = rng.uniform(300, 500, len(esc))
    esc = esc.drop(index=rng.choice(len(esc), 500, replace=False))
    log.tables["esc"] = esc
    series = run_series_from_flightlog(log, t_start_s=0.5, t_end_s=2.5)
    window = esc[(esc["t"] >= 0.5) & (esc["t"] <= 2.5)]
    old = window.pivot_table(index="t", columns="rotor", values="speed", aggfunc="last")
    old = old.reindex(columns=[1, 2, 3, 4, 5, 6]).sort_index()
    np.testing.assert_array_equal(series.t_rotor_s, old.index.to_numpy())
    np.testing.assert_array_equal(series.rotor_speed_rad_s, old.to_numpy())
    assert np.isnan(series.rotor_speed_rad_s).any()
