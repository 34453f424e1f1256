"""Clock mapping: TIMESYNC least squares, angular-rate cross-correlation, Vicon latency."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import signal
from scipy.spatial.transform import Rotation

from fahex_analysis.flightlog import Provenance
from fahex_analysis.ingest import clock
from fahex_analysis.ingest.mavlink_reader import read_tlog
from fahex_analysis.logformat.tlog_writer import write_run_tlog

START_NS = 1_700_000_000_000_000_000


def _moving_imu(duration_s: float = 30.0, seed: int = 1) -> pd.DataFrame:
    """500 Hz IMU with band-limited (≈3 Hz) random rotation, rad/s."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration_s * 500)) / 500.0
    b, a = signal.butter(2, 3.0 / 250.0)
    g = signal.lfilter(b, a, rng.normal(size=(3, t.size)), axis=1) * 20.0
    return pd.DataFrame(
        {"t": t, "ax": 0.0, "ay": 0.0, "az": 9.81, "gx": g[0], "gy": g[1], "gz": g[2]}
    )


def _truth_ns(imu: pd.DataFrame) -> np.ndarray:
    return START_NS + np.round(imu["t"].to_numpy() * 1e9).astype(np.int64)


@pytest.mark.parametrize(("offset_s", "drift_ppm"), [(123.456, 40.0), (3.0, -80.0)])
def test_timesync_recovers_offset_and_drift(
    tmp_path: Path, offset_s: float, drift_ppm: float
) -> None:
    imu = _moving_imu()
    path = tmp_path / "fc.tlog"
    write_run_tlog(
        path,
        {"imu": imu},
        start_ns=START_NS,
        fc_offset_s=offset_s,
        fc_drift_ppm=drift_ppm,
        timesync_rate_hz=1.0,
    )
    tables = read_tlog(path, Provenance())
    mapping = clock.fit_timesync(tables["timesync"])
    assert mapping.method == "timesync" and mapping.n == 30
    assert mapping.drift_ppm == pytest.approx(drift_ppm, abs=0.05)
    err_ns = mapping.apply(tables["imu"]["t_ns"].to_numpy()) - _truth_ns(imu)
    assert np.max(np.abs(err_ns)) < 1_000_000  # within 1 ms (in fact µs: stamp quantisation)
    assert np.max(np.abs(err_ns)) < 2_000


def test_timesync_uncertainty_with_jitter() -> None:
    rng = np.random.default_rng(5)
    ts1 = START_NS + np.arange(60, dtype=np.int64) * 1_000_000_000
    up = rng.uniform(0.5e6, 3e6, ts1.size).astype(np.int64)  # asymmetric jittery link
    down = rng.uniform(0.5e6, 3e6, ts1.size).astype(np.int64)
    fc_of = lambda c: 5_000_000_000 + np.round((c - START_NS) * (1 + 25e-6)).astype(np.int64)  # noqa: E731
    tc1 = fc_of(ts1 + up)
    sync = pd.DataFrame({"t_ns": ts1 + up + down, "tc1": tc1, "ts1": ts1})
    mapping = clock.fit_timesync(sync)
    probe = START_NS + np.array([0, 30_000_000_000, 59_000_000_000])
    err = mapping.apply(fc_of(probe)) - probe
    assert np.max(np.abs(err)) < 1_000_000
    assert 0.0 < mapping.offset_std_s < 1e-3 and mapping.residual_rms_s > 1e-4
    assert mapping.drift_ppm == pytest.approx(25.0, abs=3 * mapping.drift_std_ppm + 1.0)
    with pytest.raises(clock.ClockSyncError, match="TIMESYNC"):
        clock.fit_timesync(sync.iloc[:1])


def test_xcorr_without_timesync_within_a_few_ms(tmp_path: Path) -> None:
    imu = _moving_imu()
    path = tmp_path / "fc.tlog"
    write_run_tlog(
        path,
        {"imu": imu},
        start_ns=START_NS,
        fc_offset_s=77.7,
        fc_drift_ppm=50.0,
        timesync_rate_hz=0.0,
    )
    tables = read_tlog(path, Provenance())
    assert "timesync" not in tables
    ref = imu.assign(t_ns=_truth_ns(imu)).drop(columns="t")
    mapping = clock.fit_xcorr_imu(tables["imu"], ref)
    assert mapping.method == "xcorr" and mapping.n >= 3
    err_ns = mapping.apply(tables["imu"]["t_ns"].to_numpy()) - _truth_ns(imu)
    assert np.max(np.abs(err_ns)) < 3_000_000  # a few ms; measured ≈ 0.2 ms
    assert mapping.drift_ppm == pytest.approx(50.0, abs=20.0)


def test_xcorr_refuses_signals_without_motion() -> None:
    t = np.arange(5000, dtype=np.int64) * 2_000_000
    rng = np.random.default_rng(0)
    with pytest.raises(clock.ClockSyncError, match="do not correlate"):
        clock.fit_xcorr(t, rng.normal(size=t.size), t + 10**9, rng.normal(size=t.size))


def test_vicon_latency_from_pose_derived_rate() -> None:
    imu = _moving_imu(duration_s=20.0, seed=2)
    t_imu = _truth_ns(imu)
    w = imu[["gx", "gy", "gz"]].to_numpy()
    # Integrate body rates into an attitude, then sample it late by 8 ms at 250 Hz.
    r = [Rotation.identity()]
    for k in range(1, len(w)):
        r.append(r[-1] * Rotation.from_rotvec(w[k - 1] * 0.002))
    quats = Rotation.concatenate(r).as_quat(scalar_first=True)
    latency_ns = 8_000_000
    idx = np.arange(0, len(w), 2)
    pose = pd.DataFrame(
        {
            "t_ns": t_imu[idx] + latency_ns,
            "qw": quats[idx, 0],
            "qx": quats[idx, 1],
            "qy": quats[idx, 2],
            "qz": quats[idx, 3],
        }
    )
    est, std = clock.estimate_latency(pose, imu.assign(t_ns=t_imu))
    # + 1 ms: the forward-Euler integration above lags the rates by half of its 2 ms step.
    assert est == pytest.approx(0.008 + 0.001, abs=0.0015)
    assert 0.0 < std < 0.002
