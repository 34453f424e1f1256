"""The fast MCAP ingest path gives what the general one gives, without scipy (issue 9, 14).

Pins the replacements made for speed: the project's quaternion code for scipy's Rotation in
the converters and the Vicon latency, numpy's FFT for scipy's in the latency's correlation, the
per-channel gather through the message indexes for the walk by record headers, the one-gather
constant check of the bulk decoder, the memoised schema parser and the hash computed beside a
no-cache ingest.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from fahex_analysis.flightlog import Provenance, RunId
from fahex_analysis.ingest import clock
from fahex_analysis.ingest import ros_reader as rr
from fahex_analysis.ingest.load import load_flightlog
from fahex_analysis.ingest.topics import TopicMap
from fahex_analysis.logformat.cdr import NotFixedLayout, fixed_layout
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.logformat.messages import build_typestore, parse_schema, schema_text
from fahex_analysis.logformat.samples import random_run_tables
from fahex_analysis.logformat.tables import _rotate


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("speed") / "exp1_geo_nominal_run01.mcap"
    tables = random_run_tables(np.random.default_rng(4), 3.0)
    write_run_mcap(
        path, tables, run=RunId("exp1", "geo", "nominal", 1), metadata={}, start_ns=10**18
    )
    return path


def test_rotate_matches_scipy_rotation() -> None:
    rng = np.random.default_rng(0)
    q = rng.standard_normal((2000, 4)) * 3.0  # not unit: both normalise
    q[5] = 0.0
    q[7, 2] = np.nan
    v = rng.standard_normal((2000, 3)) * 10.0
    cols = {f"q{a}": q[:, i] for i, a in enumerate("wxyz")}
    xyzw = np.roll(q, -1, axis=1)
    valid = np.all(np.isfinite(xyzw), axis=1) & (np.linalg.norm(xyzw, axis=1) > 0)
    xyzw[~valid] = (0.0, 0.0, 0.0, 1.0)
    for inverse in (False, True):
        expected = Rotation.from_quat(xyzw).apply(v, inverse=inverse)
        expected[~valid] = np.nan
        got = _rotate(cols, v, inverse)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
        assert np.array_equal(np.isnan(got), np.isnan(expected))


def test_angular_rate_from_pose_matches_scipy() -> None:
    rng = np.random.default_rng(1)
    steps = Rotation.from_rotvec(rng.standard_normal((3000, 3)) * 0.01)
    r = [Rotation.identity()]
    for step in steps:
        r.append(r[-1] * step)
    q = Rotation.concatenate(r).as_quat(scalar_first=True)
    q[::5] *= -1.0  # the sign of a quaternion is arbitrary
    t = np.arange(len(q), dtype=np.int64) * 4_000_000
    rot = Rotation.from_quat(q, scalar_first=True)
    expected = (rot[:-1].inv() * rot[1:]).as_rotvec() / 0.004
    mid, w = clock.angular_rate_from_pose(t, q)
    np.testing.assert_allclose(w, expected, rtol=0, atol=1e-11)
    assert np.array_equal(mid, t[:-1] + 2_000_000)


@pytest.mark.parametrize("n", [2, 3, 102, 1000, 4097])
def test_latency_correlation_by_numpy_fft_equals_scipy(n: int) -> None:
    from scipy import fft

    rng = np.random.default_rng(n)
    base = np.cumsum(rng.standard_normal(n + 40))
    a = base[10 : 10 + n] + 0.05 * rng.standard_normal(n)
    b = base[17 : 17 + n]
    np.testing.assert_allclose(
        clock._correlate_numpy(a, b), clock._correlate_full(a, b), rtol=0, atol=1e-9 * n
    )
    assert clock._fast_len(2 * n - 1) == fft.next_fast_len(2 * n - 1, True)
    lag, quality = clock._lag_samples(a, b, 100)
    np_lag, np_quality = clock._lag_samples(a, b, 100, clock._correlate_numpy)
    assert np_lag == pytest.approx(lag, abs=1e-9)
    assert np_quality == pytest.approx(quality, abs=1e-12)


def test_decode_matrix_refuses_any_changed_constant_byte() -> None:
    store = build_typestore()
    strings = {"header.frame_id": "world", "child_frame_id": "fahex/base_link"}
    layout = fixed_layout(store.fielddefs, "nav_msgs/msg/Odometry", strings)
    rows = np.frombuffer(bytearray(layout.template() * 4), np.uint8).reshape(4, -1)
    assert len(layout.decode_matrix(rows)) == 4
    for offset, data in layout.constants:
        for i in range(len(data)):
            bad = rows.copy()
            bad[2, offset + i] ^= 0x20
            with pytest.raises(NotFixedLayout, match="vary"):
                layout.decode_matrix(bad)


def test_parse_schema_memo_returns_independent_copies() -> None:
    text = schema_text("nav_msgs/msg/Odometry")
    first = parse_schema("nav_msgs/msg/Odometry", text)
    second = parse_schema("nav_msgs/msg/Odometry", text)
    assert first == second
    first["nav_msgs/msg/Odometry"][1].clear()
    assert second["nav_msgs/msg/Odometry"][1]
    assert parse_schema("nav_msgs/msg/Odometry", text) == second


def _read(path: Path) -> tuple[dict[str, pd.DataFrame], Provenance]:
    prov = Provenance()
    return rr.read_ros_log(path, TopicMap(), prov), prov


def _assert_same(
    a: tuple[dict[str, pd.DataFrame], Provenance], b: tuple[dict[str, pd.DataFrame], Provenance]
) -> None:
    assert a[0].keys() == b[0].keys()
    for name in a[0]:
        pd.testing.assert_frame_equal(a[0][name], b[0][name])
    assert a[1] == b[1]


def test_indexed_gather_equals_walk_by_headers(log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fast = _read(log)
    calls: list[bool] = []
    original = rr._McapWalker._gather_indexed

    def spy(self: rr._McapWalker, data: bytes, by_channel: dict[int, np.ndarray]) -> bool:
        calls.append(original(self, data, by_channel))
        return calls[-1]

    monkeypatch.setattr(rr._McapWalker, "_gather_indexed", spy)
    _assert_same(_read(log), fast)
    assert calls and all(calls)  # the fast path did read every chunk of the clean log
    monkeypatch.setattr(rr._McapWalker, "_gather_indexed", lambda *_: False)
    _assert_same(_read(log), fast)


def test_index_naming_the_wrong_channel_falls_back(
    log: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clean = _read(log)
    original = rr._McapWalker._index
    fell_back: list[bool] = []
    original_gather = rr._McapWalker._gather_indexed

    def swapped(self: rr._McapWalker, *args: object) -> bool:
        done = original(self, *args)  # type: ignore[arg-type]
        for plan in self.plan:
            if plan.offsets and len(plan.offsets) >= 2:
                a, b = list(plan.offsets)[:2]
                plan.offsets[a], plan.offsets[b] = plan.offsets[b], plan.offsets[a]
        return done

    def gather(self: rr._McapWalker, data: bytes, by_channel: dict[int, np.ndarray]) -> bool:
        fell_back.append(not original_gather(self, data, by_channel))
        return not fell_back[-1]

    monkeypatch.setattr(rr._McapWalker, "_index", swapped)
    monkeypatch.setattr(rr._McapWalker, "_gather_indexed", gather)
    # The headers say which channel each record is on: the general path gathers it right.
    _assert_same(_read(log), clean)
    assert fell_back and all(fell_back)


def test_no_cache_ingest_records_the_file_hash(log: Path, tmp_path: Path) -> None:
    flightlog = load_flightlog(log, use_cache=False)
    (source,) = flightlog.provenance.sources
    data = log.read_bytes()
    assert source.sha256 == hashlib.sha256(data).hexdigest()
    assert source.size == len(data)
    empty = tmp_path / "exp1_geo_nominal_run02.mcap"
    empty.write_bytes(b"")
    with pytest.raises(Exception, match="empty"):
        load_flightlog(empty, use_cache=False)


def test_block_gather_equals_the_payload_by_payload_decode(
    log: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Fields gathered in blocks of adjacent fields decode as each payload on its own does."""
    from fahex_analysis.ingest import channels

    fast = _read(log)
    blocks: list[int] = []
    original = channels._blocks

    def counting(*args: object) -> list[object]:
        made = original(*args)  # type: ignore[arg-type]
        blocks.append(len(made))
        return made  # type: ignore[return-value]

    monkeypatch.setattr(channels, "_blocks", counting)
    _read(log)
    assert blocks and sum(blocks) < 0.5 * sum(len(c) for c in fast[0].values())

    def refuse(*_: object) -> None:
        raise NotFixedLayout("test: no bulk decode")

    monkeypatch.setattr(channels.Bulk, "add", refuse)  # every channel decoded payload by payload
    slow = _read(log)
    assert slow[0].keys() == fast[0].keys()
    for name in fast[0]:
        pd.testing.assert_frame_equal(slow[0][name], fast[0][name])


def test_typestores_are_shared_and_bounded() -> None:
    defs = parse_schema("nav_msgs/msg/Odometry", schema_text("nav_msgs/msg/Odometry"))
    assert rr._typestore(defs) is rr._typestore(
        parse_schema("nav_msgs/msg/Odometry", schema_text("nav_msgs/msg/Odometry"))
    )
    for i in range(rr._TYPESTORES_MAX + 5):
        rr._typestore({f"test_msgs/msg/T{i}": ([], [("x", (1, ("float64", 0)))])})
    assert len(rr._TYPESTORES) == rr._TYPESTORES_MAX


def test_block_columns_grow_past_the_indexed_count(
    log: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """More messages than the indexes announced: every block grows and keeps what it held."""
    fast = _read(log)
    real = rr.Bulk

    def small(prefixes: tuple[str, ...] | None, capacity: int) -> object:
        return real(prefixes, 1)  # room for one message: every chunk group grows the blocks

    monkeypatch.setattr(rr, "Bulk", small)
    grown = _read(log)
    for name in fast[0]:
        pd.testing.assert_frame_equal(grown[0][name], fast[0][name])
