"""Metrics stage: error signals, windows, per-run and campaign statistics, comparisons.

Every FlightLog here is synthetic, built in the test with an analytic answer.
"""

from __future__ import annotations

import json
import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pandas as pd
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from fahex_analysis.errors import ConfigError, EmptyWindowError, MissingSignalError
from fahex_analysis.flightlog import CONTROLLER_COLUMNS, TABLE_COLUMNS, FlightLog, RunId
from fahex_analysis.metrics import (
    COMPARE_COLUMNS,
    CSV_COLUMNS,
    RUN_COLUMNS,
    Axis,
    CampaignMetrics,
    Window,
    WindowKind,
    bootstrap_interval,
    error_signals,
    euler_zyx_deg,
    evaluation_window,
    load_windows,
    quat_multiply_wxyz,
    rotation_from_wxyz,
    run_metrics,
    step_windows,
    welch_interval,
    wrap_deg,
)

FloatArray = npt.NDArray[np.float64]
RATE_HZ = 250.0
RUN = RunId("exp1", "geo", "nominal", 1)


def quat_wxyz(roll_deg: float, pitch_deg: float, yaw_deg: float) -> FloatArray:
    """Quaternion (w, x, y, z) of intrinsic ZYX angles (yaw, pitch, roll) in degrees."""
    xyzw = Rotation.from_euler("ZYX", [yaw_deg, pitch_deg, roll_deg], degrees=True).as_quat()
    return np.asarray(xyzw[[3, 0, 1, 2]], dtype=np.float64)


def quats_from_roll(roll_deg: FloatArray) -> FloatArray:
    """(N, 4) quaternions (w, x, y, z) of pure roll angles in degrees."""
    half = np.radians(roll_deg) / 2.0
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), np.sin(half), zeros, zeros], axis=1)


def make_log(
    t: FloatArray,
    p: FloatArray,
    q: FloatArray,
    *,
    p_ref: FloatArray | None = None,
    q_ref: FloatArray | None = None,
    t_ctrl: FloatArray | None = None,
    setpoints: list[tuple[float, FloatArray]] | None = None,
    events: list[tuple[float, str]] | None = None,
    run: RunId | None = RUN,
) -> FlightLog:
    """A FlightLog with pose (t, p, q), a controller reference, setpoints and events.

    ``p_ref``/``q_ref`` default to the pose itself (zero error); rows follow ``t_ctrl`` (default
    ``t``); a single (3,)/(4,) value is broadcast.
    """
    n = t.shape[0]
    pose = pd.DataFrame({"t": t})
    for i, c in enumerate(("x", "y", "z")):
        pose[c] = p[:, i]
    for i, c in enumerate(("qw", "qx", "qy", "qz")):
        pose[c] = q[:, i]

    tc = t if t_ctrl is None else t_ctrl
    m = tc.shape[0]
    ctrl = pd.DataFrame({c: np.zeros(m) for c in CONTROLLER_COLUMNS})
    ctrl["t"] = tc
    ctrl["controller"] = run.controller if run else "geo"
    ctrl["rate_hz"] = 500.0
    pr = p if p_ref is None else np.broadcast_to(p_ref, (m, 3)) if p_ref.ndim == 1 else p_ref
    qr = q if q_ref is None else np.broadcast_to(q_ref, (m, 4)) if q_ref.ndim == 1 else q_ref
    assert pr.shape[0] == m and qr.shape[0] == m, "reference rows must match t_ctrl"
    for i, c in enumerate(("p_ref_x", "p_ref_y", "p_ref_z")):
        ctrl[c] = pr[:, i]
    for i, c in enumerate(("q_ref_w", "q_ref_x", "q_ref_y", "q_ref_z")):
        ctrl[c] = qr[:, i]

    sp_rows = setpoints if setpoints is not None else [(float(t[0]), quat_wxyz(0, 0, 0))]
    sp = pd.DataFrame(
        [(ts, 0.0, 0.0, 1.0, *qs.tolist()) for ts, qs in sp_rows], columns=TABLE_COLUMNS["setpoint"]
    )
    ev = pd.DataFrame(
        [(te, name, "") for te, name in (events or [])], columns=TABLE_COLUMNS["events"]
    ).astype({"t": "float64"})
    assert n == len(pose)
    return FlightLog(
        tables={"pose": pose, "controller": ctrl, "setpoint": sp, "events": ev}, run=run
    )


def hover(n: int, offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> tuple[FloatArray, ...]:
    """Times at 250 Hz, level attitude at (0, 0, 1) and a reference shifted by ``offset``."""
    t = np.arange(n) / RATE_HZ
    p = np.tile([0.0, 0.0, 1.0], (n, 1))
    q = np.tile(quat_wxyz(0, 0, 0), (n, 1))
    return t, p, q, p + np.asarray(offset)


# --- signals -------------------------------------------------------------------------------


def test_constant_offset_gives_mean_equal_peak() -> None:
    t, p, q, p_ref = hover(1000, (0.1, -0.1, 0.1))
    log = make_log(
        t, p, q, p_ref=p_ref, events=[(0.5, "experiment_start"), (3.5, "experiment_end")]
    )
    rm = run_metrics(log)
    for name in ("dx", "dy", "dz"):
        assert rm.stats(name).mean == pytest.approx(0.1, abs=1e-12)
        assert rm.stats(name).peak == pytest.approx(0.1, abs=1e-12)
    assert rm.e_pos.mean == pytest.approx(0.1 * math.sqrt(3.0), abs=1e-12)
    assert rm.e_lon.peak == pytest.approx(0.0, abs=1e-9)
    # Inclusive window: samples k/250 for k = 125 .. 875.
    assert rm.n_samples == 751
    assert (rm.window.t_start, rm.window.t_end) == (0.5, 3.5)
    assert rm.window.source == "events..events"
    assert rm.n_nan == 0
    # Signed error is p_ref − p.
    sig = error_signals(log)
    assert sig.ex[0] == pytest.approx(0.1) and sig.ey[0] == pytest.approx(-0.1)


def test_yaw_wrap_and_quaternion_sign_give_zero_error() -> None:
    n = 20
    t, p, _, _ = hover(n)
    q_meas = np.tile(quat_wxyz(0, 0, 10), (n, 1))
    q_ref = np.tile(quat_wxyz(0, 0, 370), (n, 1))
    sig = error_signals(make_log(t, p, q_meas, q_ref=q_ref))
    assert np.max(np.abs(sig.e_yaw)) < 1e-9
    assert np.max(np.abs(sig.e_roll)) < 1e-9

    q_any = np.tile(quat_wxyz(20, -10, 170), (n, 1))
    sig = error_signals(make_log(t, p, q_any, q_ref=-q_any))
    for arr in (sig.e_roll, sig.e_pitch, sig.e_yaw, sig.e_lon):
        assert np.max(np.abs(arr)) < 1e-9

    # Across ±180°: reference 179°, measured −179° → −2°, never 358°.
    sig = error_signals(
        make_log(t, p, np.tile(quat_wxyz(0, 0, -179), (n, 1)), q_ref=quat_wxyz(0, 0, 179))
    )
    np.testing.assert_allclose(sig.e_yaw, -2.0, atol=1e-9)
    assert wrap_deg(-180.0) == 180.0 and wrap_deg(540.0) == 180.0 and wrap_deg(-190.0) == 170.0


def test_known_roll_and_pitch_error() -> None:
    n = 30
    t, p, q, _ = hover(n)
    sig = error_signals(make_log(t, p, q, q_ref=quat_wxyz(3, 0, 0)))
    np.testing.assert_allclose(sig.e_roll, 3.0, atol=1e-9)  # reference minus measured
    np.testing.assert_allclose(sig.e_pitch, 0.0, atol=1e-9)
    np.testing.assert_allclose(sig.e_lon, 3.0, atol=1e-9)

    sig = error_signals(make_log(t, p, q, q_ref=quat_wxyz(3, 4, 0)))
    np.testing.assert_allclose(sig.e_roll, 3.0, atol=1e-9)
    np.testing.assert_allclose(sig.e_pitch, 4.0, atol=1e-9)
    np.testing.assert_allclose(sig.e_lon, 5.0, atol=1e-9)

    # q_ref ⊗ q⁻¹ is a world-frame error: at 90° yaw a body roll error of 3° is a pitch error.
    q_yawed = np.tile(quat_wxyz(0, 0, 90), (n, 1))
    sig = error_signals(make_log(t, p, q_yawed, q_ref=quat_wxyz(3, 0, 90)))
    np.testing.assert_allclose(sig.e_pitch, 3.0, atol=1e-9)
    np.testing.assert_allclose(sig.e_roll, 0.0, atol=1e-9)


def test_asof_join_uses_latest_reference_without_lookahead() -> None:
    t_ctrl = np.arange(0.0, 2.0, 0.002)
    p_ref = np.zeros((t_ctrl.size, 3))
    p_ref[t_ctrl >= 1.0 - 1e-12, 0] = 1.0
    t = np.array([-0.01, 0.99, 0.995, 0.999, 1.0, 1.001, 1.005])
    p = np.zeros((t.size, 3))
    q = np.tile(quat_wxyz(0, 0, 0), (t.size, 1))
    log = make_log(
        t,
        p,
        q,
        p_ref=p_ref,
        q_ref=quat_wxyz(0, 0, 0)[None, :].repeat(t_ctrl.size, 0),
        t_ctrl=t_ctrl,
    )
    sig = error_signals(log)
    # Before the first tick there is no reference: invalid, NaN.
    assert not sig.valid[0] and math.isnan(sig.ex[0])
    np.testing.assert_array_equal(sig.ex[1:], [0.0, 0.0, 0.0, 1.0, 1.0, 1.0])


def test_nan_samples_are_excluded_and_counted() -> None:
    t, p, q, p_ref = hover(200, (0.1, 0.0, 0.0))
    p[10:17, 0] = np.nan  # 7 position dropouts
    q[50:53] = np.nan  # 3 attitude dropouts
    q[90:92] = 0.0  # 2 zero-norm quaternions
    rm = run_metrics(make_log(t, p, q, p_ref=p_ref))
    assert rm.n_nan == 12
    assert rm.n_samples == 200 - 12
    assert rm.dx.mean == pytest.approx(0.1, abs=1e-12)
    assert rm.e_pos_moments.n == 188 and np.isfinite(rm.e_pos_moments.mean)


def test_pooled_moments_equal_the_statistics_of_the_joined_samples() -> None:
    """A case's pooled mean and std from its runs' moments, as from all samples at once."""
    from fahex_analysis.metrics.run_stats import Moments, pooled

    rng = np.random.default_rng(5)
    runs = [rng.gamma(2.0, 0.03, n) + k for k, n in enumerate((500, 1, 2400, 37))]
    both = pooled([Moments.of(r) for r in runs] + [Moments.of(np.empty(0))])
    joined = np.concatenate(runs)
    assert both.n == joined.size
    assert both.mean == pytest.approx(np.mean(joined), rel=1e-14)
    assert np.sqrt(both.m2 / (both.n - 1)) == pytest.approx(np.std(joined, ddof=1), rel=1e-13)
    assert pooled([]).n == 0


def test_empty_or_short_window_raises() -> None:
    t, p, q, _ = hover(500)
    log = make_log(t, p, q, events=[(1.0, "experiment_start"), (1.02, "experiment_end")])
    with pytest.raises(
        EmptyWindowError, match=r"exp1_geo_nominal_run01: evaluation window.*6 valid"
    ):
        run_metrics(log)
    with pytest.raises(EmptyWindowError, match="0 valid"):
        run_metrics(log, window=Window(10.0, 11.0, WindowKind.EVALUATION))


def test_missing_inputs_are_clear_errors() -> None:
    t, p, q, _ = hover(50)
    log = make_log(t, p, q)
    del log.tables["controller"]
    assert error_signals(log).reference == "setpoint"  # issue 10: the setpoint is a reference
    del log.tables["setpoint"]
    with pytest.raises(MissingSignalError, match="controller or setpoint"):
        error_signals(log)
    with pytest.raises(ConfigError, match="no run identity"):
        run_metrics(make_log(t, p, q, run=None))


# --- windows -------------------------------------------------------------------------------


def test_evaluation_window_fallback() -> None:
    t, p, q, _ = hover(1000)
    sp = [(0.2, quat_wxyz(0, 0, 0)), (0.2 + 0.0, quat_wxyz(0, 0, 0)), (1.4, quat_wxyz(8, 0, 0))]
    w = evaluation_window(make_log(t, p, q, setpoints=sp))
    assert (w.t_start, w.t_end, w.source) == (1.4, t[-1], "setpoint..pose")
    # A setpoint that never changes: its first row; an experiment_end event closes the window.
    w = evaluation_window(make_log(t, p, q, setpoints=sp[:1], events=[(3.0, "experiment_end")]))
    assert (w.t_start, w.t_end, w.source) == (0.2, 3.0, "setpoint..events")


EXP1_SEQUENCE = [
    (0.0, (0, 0, 0)),
    (2.0, (8, 0, 0)),
    (4.0, (0, 0, 0)),
    (6.0, (-8, 0, 0)),
    (8.0, (0, 0, 0)),
    (10.0, (0, 8, 0)),
    (12.0, (0, 0, 0)),
    (14.0, (0, -8, 0)),
    (16.0, (0, 0, 0)),
    (18.0, (0, 0, 45)),
    (20.0, (0, 0, 0)),
    (22.0, (0, 0, -45)),
    (24.0, (0, 0, 0)),
]


def test_step_windows_follow_the_active_axis() -> None:
    t, p, q, _ = hover(int(27 * RATE_HZ))
    sp = [(ts, quat_wxyz(*a)) for ts, a in EXP1_SEQUENCE]
    log = make_log(
        t, p, q, setpoints=sp, events=[(1.0, "experiment_start"), (26.0, "experiment_end")]
    )
    windows = step_windows(log)
    assert [(w.axis, w.t_start, w.t_end) for w in windows] == [
        (Axis.ROLL, 2.0, 10.0),
        (Axis.PITCH, 10.0, 18.0),
        (Axis.YAW, 18.0, 26.0),
    ]
    assert all(w.kind is WindowKind.STEP for w in windows)


class Detected(NamedTuple):
    t_start: float
    t_end: float


def test_load_windows_from_events_or_detection() -> None:
    t, p, q, _ = hover(int(20 * RATE_HZ))
    ev = [(1.0, "experiment_start"), (5.0, "load_on"), (9.0, "load_off"), (19.0, "experiment_end")]
    loads = load_windows(make_log(t, p, q, events=ev))
    assert [(w.t_start, w.t_end, w.source) for w in loads] == [(5.0, 9.0, "events")]
    # load_on without load_off lasts to the end of the evaluation window.
    loads = load_windows(make_log(t, p, q, events=ev[:2] + ev[3:]))
    assert [(w.t_start, w.t_end) for w in loads] == [(5.0, 19.0)]
    # No load events: the replay stage's detections, clipped to the evaluation window.
    plain = make_log(t, p, q, events=[ev[0], ev[3]])
    loads = load_windows(plain, detected=[Detected(5.1, 9.2), (0.0, 2.0)])
    assert [(w.t_start, w.t_end, w.source) for w in loads] == [
        (1.0, 2.0, "detected"),
        (5.1, 9.2, "detected"),
    ]
    assert load_windows(plain) == []
    with pytest.raises(ConfigError, match="detected load window"):
        load_windows(plain, detected=[(3.0, 2.0)])
    rm = run_metrics(plain, detected_loads=[Detected(5.1, 9.2)])
    assert rm.loads == (Window(5.1, 9.2, WindowKind.LOAD, source="detected"),)


# --- rise time -----------------------------------------------------------------------------


def test_first_order_roll_step_rise_time_is_tau_ln9() -> None:
    tau = 0.1
    t = np.arange(int(20 * RATE_HZ)) / RATE_HZ
    roll = np.zeros_like(t)
    up = (t >= 5.0) & (t < 10.0)
    roll[up] = 8.0 * (1.0 - np.exp(-(t[up] - 5.0) / tau))
    # Step back to 0 at t = 10 that only recovers 3° of 8°: never reaches 90 %.
    down = t >= 10.0
    roll[down] = 8.0 - 3.0 * (1.0 - np.exp(-(t[down] - 10.0) / tau))
    q = quats_from_roll(roll)
    p = np.tile([0.0, 0.0, 1.0], (t.size, 1))
    sp = [
        (0.0, quat_wxyz(0, 0, 0)),
        (5.0, quat_wxyz(8, 0, 0)),
        (10.0, quat_wxyz(0, 0, 0)),
        (15.0, quat_wxyz(1, 0, 0)),  # below 2°: not a rise-time step
    ]
    log = make_log(t, p, q, setpoints=sp, q_ref=quat_wxyz(0, 0, 0))
    rm = run_metrics(log, window=Window(0.0, float(t[-1]), WindowKind.EVALUATION))
    assert rm.n_roll_steps == 2 and rm.n_roll_reached == 1
    first, second = rm.roll_steps
    assert first.rise_s is not None
    assert first.rise_s == pytest.approx(tau * math.log(9.0), abs=1.0 / RATE_HZ)
    assert rm.rise_roll == first.rise_s
    assert not second.reached and second.rise_s is None
    assert second.roll_at_step_deg == pytest.approx(8.0, abs=1e-6)
    table = rm.roll_steps_to_pandas()
    assert table["reached"].tolist() == [True, False]
    assert math.isnan(table["rise_s"].iloc[1])
    runs = rm.to_pandas().set_index(["metric", "statistic"])
    assert runs.loc[("rise_roll", "not_reached"), "value"] == 1.0
    assert runs.loc[("rise_roll", "mean"), "n_samples"] == 1


# --- over runs -----------------------------------------------------------------------------


def test_pooled_versus_run_level_statistics_by_hand() -> None:
    # Run 1: 30 samples at 0.1 m; run 2: 10 samples at 0.4 m (x offset only).
    runs = []
    for idx, (n, off) in enumerate([(30, 0.1), (10, 0.4)], start=1):
        t, p, q, p_ref = hover(n, (off, 0.0, 0.0))
        log = make_log(t, p, q, p_ref=p_ref, run=RunId("exp4", "indi", "50hz", idx))
        runs.append(run_metrics(log))
    table = CampaignMetrics.from_runs(runs).to_pandas()
    e_pos = table[table["metric"] == "e_pos"].set_index("statistic")
    assert e_pos.loc["pooled_mean", "value"] == pytest.approx(7.0 / 40.0, abs=1e-12)
    assert e_pos.loc["pooled_std", "value"] == pytest.approx(math.sqrt(0.675 / 39.0), abs=1e-12)
    assert e_pos.loc["run_mean", "value"] == pytest.approx(0.25, abs=1e-12)
    assert e_pos.loc["run_std", "value"] == pytest.approx(0.3 / math.sqrt(2.0), abs=1e-12)
    assert e_pos.loc["mean", "value"] == pytest.approx(0.25, abs=1e-12)
    assert (e_pos["n_runs"] == 2).all() and (e_pos["n_samples"] == 40).all()
    assert "pooled_mean" not in set(table.loc[table["metric"] == "dx", "statistic"])


def campaign(seed_offsets: dict[str, list[float]]) -> CampaignMetrics:
    """An exp1 campaign: one run per x offset listed per controller (plus a roll step)."""
    runs = []
    for controller, offsets in seed_offsets.items():
        for idx, off in enumerate(offsets, start=1):
            t, p, q, p_ref = hover(300, (off, 0.0, 0.0))
            sp = [(0.0, quat_wxyz(0, 0, 0)), (0.4, quat_wxyz(8, 0, 0))]
            log = make_log(
                t, p, q, p_ref=p_ref, setpoints=sp, run=RunId("exp1", controller, "nominal", idx)
            )
            runs.append(run_metrics(log, window=Window(0.0, 1.2, WindowKind.EVALUATION)))
    return CampaignMetrics.from_runs(runs)


def test_csv_layout_and_determinism() -> None:
    offsets = {"indi": [0.01, 0.02, 0.04], "geo": [0.1, 0.12, 0.14]}
    a, b = campaign(offsets), campaign(offsets)
    ta, tb = a.to_pandas(), b.to_pandas()
    assert list(ta.columns) == [
        "experiment",
        "controller",
        "condition",
        "metric",
        "statistic",
        "value",
        "unit",
        "n_runs",
        "n_samples",
    ]
    assert list(ta.columns) == CSV_COLUMNS
    pd.testing.assert_frame_equal(ta, tb)
    assert ta.to_csv(index=False) == tb.to_csv(index=False)
    assert json.dumps(a.to_json_dict(), allow_nan=False) == json.dumps(b.to_json_dict())
    pd.testing.assert_frame_equal(a.compare(), b.compare())
    doc = a.to_json_dict()
    assert doc["definitions"]["e_lon"] == "docs/metrics.md#longitudinal-attitude-error"
    assert doc["n_runs"] == 6 and [c["n_runs"] for c in doc["cases"]] == [3, 3]
    run0 = doc["cases"][0]["runs"][0]
    assert run0["stem"] == "exp1_geo_nominal_run01" and run0["window"]["t_end"] == 1.2
    assert doc["cases"][0]["metrics"]["dx"]["mean"]["value"] == pytest.approx(0.12)
    # Spec order: geo before indi; metrics and statistics in their listed order.
    assert ta["controller"].iloc[0] == "geo" and ta["controller"].iloc[-1] == "indi"
    geo = ta[ta["controller"] == "geo"]
    assert geo["metric"].iloc[:4].tolist() == ["dx"] * 4
    assert geo["statistic"].iloc[:4].tolist() == ["mean", "peak", "run_mean", "run_std"]
    assert geo["metric"].iloc[-1] == "rise_roll"
    assert list(a.runs_to_pandas().columns) == RUN_COLUMNS
    units = dict(zip(ta["metric"], ta["unit"], strict=False))
    assert units["dx"] == "m" and units["e_lon"] == "deg" and units["e_pos"] == "m"


def test_geo_indi_comparison_matches_welch_by_hand() -> None:
    geo_off, indi_off = [0.1, 0.12, 0.14], [0.01, 0.02, 0.04]
    cmp = campaign({"geo": geo_off, "indi": indi_off}).compare()
    assert list(cmp.columns) == COMPARE_COLUMNS
    row = cmp[(cmp["metric"] == "dx") & (cmp["statistic"] == "mean")].iloc[0]
    g, i = np.array(geo_off), np.array(indi_off)
    diff = i.mean() - g.mean()
    va, vb = i.var(ddof=1) / 3, g.var(ddof=1) / 3
    dof = (va + vb) ** 2 / (va**2 / 2 + vb**2 / 2)
    half = stats.t.ppf(0.975, dof) * math.sqrt(va + vb)
    assert row["diff"] == pytest.approx(diff, abs=1e-12)
    assert row["ci_low"] == pytest.approx(diff - half, rel=1e-9)
    assert row["ci_high"] == pytest.approx(diff + half, rel=1e-9)
    assert row["boot_low"] <= diff <= row["boot_high"]
    assert (row["n_geo"], row["n_indi"]) == (3, 3)
    # Bootstrap is seeded: same seed → same interval, another seed → (slightly) another.
    x, y = np.random.default_rng(7).normal(size=(2, 10))
    b1 = bootstrap_interval(x, y, seed=0)
    assert b1 == bootstrap_interval(x, y, seed=0) != bootstrap_interval(x, y, seed=1)
    # Too few runs: no interval rather than a fake one.
    assert all(math.isnan(x) for x in welch_interval(i[:1], g))


@pytest.mark.parametrize(("n_indi", "n_geo"), [(3, 3), (501, 499), (7, 4)])
def test_bootstrap_in_chunks_draws_what_one_call_draws(
    n_indi: int, n_geo: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Memory flat in the number of runs (issue 10): the resamples are drawn in chunks of rows,
    and the interval is the one a single (n_boot × n) draw gives, bit for bit, odd n included."""
    from fahex_analysis.metrics import compare

    x, y = np.random.default_rng(3).normal(size=n_indi), np.random.default_rng(4).normal(size=n_geo)
    rng = np.random.default_rng(0)
    a = x[rng.integers(0, x.size, size=(10_000, x.size))].mean(axis=1)
    b = y[rng.integers(0, y.size, size=(10_000, y.size))].mean(axis=1)
    whole = tuple(float(v) for v in np.quantile(a - b, [0.025, 0.975]))
    monkeypatch.setattr(compare, "_CHUNK_ELEMENTS", 1 << 10)  # chunks of two rows
    assert bootstrap_interval(x, y, seed=0) == whole


def test_duplicate_runs_rejected_and_windows_table() -> None:
    c = campaign({"geo": [0.1]})
    with pytest.raises(ConfigError, match="appears twice"):
        CampaignMetrics.from_runs([*c.runs, *c.runs])
    windows = c.windows_to_pandas()
    assert windows["kind"].tolist() == ["evaluation", "step"]
    assert windows["source"].tolist() == ["given", "setpoint"]
    assert (windows["t_start"].tolist(), windows["t_end"].tolist()) == ([0.0, 0.4], [1.2, 1.2])
    assert windows["axis"].iloc[1] == "roll"


def test_vectorised_quaternion_helpers_agree_with_scipy() -> None:
    rng = np.random.default_rng(3)
    a = Rotation.random(500, random_state=rng)
    b = Rotation.random(500, random_state=rng)
    a_wxyz = a.as_quat()[:, [3, 0, 1, 2]]
    b_wxyz = b.as_quat()[:, [3, 0, 1, 2]]
    ypr = (a * b.inv()).as_euler("ZYX", degrees=True)
    got = euler_zyx_deg(quat_multiply_wxyz(a_wxyz, b_wxyz * [1.0, -1.0, -1.0, -1.0]))
    away = np.abs(ypr[:, 1]) < 85.0  # ZYX roll/yaw are ill-conditioned at ±90° pitch
    np.testing.assert_allclose(got[away], ypr[away][:, ::-1], atol=1e-8)
    np.testing.assert_allclose(rotation_from_wxyz(a_wxyz).as_quat(), a.as_quat(), atol=1e-12)


def test_welch_interval_is_scipys_ttest_ind() -> None:
    """The Welch interval written on scipy.special equals scipy.stats' (interval and p-value)."""
    from scipy import stats

    from fahex_analysis.metrics.compare import welch_interval

    rng = np.random.default_rng(11)
    for n1, n2 in ((2, 2), (3, 10), (10, 10), (7, 4)):
        a, b = rng.normal(0.3, 0.1, n1), rng.normal(0.25, 0.02, n2)
        res = stats.ttest_ind(a, b, equal_var=False)
        ci = res.confidence_interval(confidence_level=0.95)
        got = welch_interval(a, b)
        np.testing.assert_allclose(got, (ci.low, ci.high, res.pvalue), rtol=1e-12, atol=1e-15)
