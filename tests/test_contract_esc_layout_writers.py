"""Issue 10 §3: the flight-controller writers and readers change the ESC layout through esc_layout.

- the tlog writer's ESC_TELEMETRY_1_TO_4/_5_TO_8 come from ``esc_layout.esc_wide`` (its gap rule:
  one message pair per distinct stamp, a rotor without a sample sent as zeros);
- the MAVLink and ULog readers build their long rows with ``esc_layout.esc_long`` (named rotors,
  only the cells that are samples) in ``esc_sorted`` order, columns as ``schema`` declares;
- fahex-replay's recomputed controller table is the declared ``controller`` table.

Expected values here are written out from the message definitions, not taken from esc_layout.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fahex_analysis.esc_layout import esc_long, esc_sorted
from fahex_analysis.flightlog import Provenance
from fahex_analysis.ingest import mavlink_reader, ulog_reader
from fahex_analysis.ingest.mavlink_reader import read_tlog
from fahex_analysis.logformat.tlog_writer import write_run_tlog
from fahex_analysis.schema import TableSchemaError, check_table, reader_frame

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "reallogs"
START_NS = 1_700_000_000 * 10**9
RAD_S_PER_RPM = 2 * math.pi / 60


def rpm(speed: float) -> int:
    """ESC_TELEMETRY's rpm field (uint16) of a rotor speed in rad/s."""
    return round(speed / RAD_S_PER_RPM)


def _esc(rows: list[tuple[float, int, float]]) -> pd.DataFrame:
    """An esc table from (t, rotor, speed) rows; voltage 15 + rotor/10 V, 2 A, 40 °C."""
    t, rotor, speed = (np.array(c) for c in zip(*rows, strict=True))
    return pd.DataFrame(
        {
            "t": t.astype(np.float64),
            "rotor": rotor.astype(np.int64),
            "speed": speed.astype(np.float64),
            "voltage": 15.0 + rotor / 10.0,
            "current": 2.0,
            "temperature": 40.0,
        }
    )


def _esc_messages(path: Path) -> list[mavlink2.MAVLink_message]:
    """ESC_TELEMETRY_* messages of a tlog, in file order (pymavlink's own parser)."""
    data, pos, out = path.read_bytes(), 0, []
    parser = mavlink2.MAVLink(None)
    while pos < len(data):
        length = data[pos + 9]
        frame = data[pos + 8 : pos + 8 + 10 + length + 2]
        pos += 8 + len(frame)
        msg = parser.decode(bytearray(frame))
        if msg.get_type().startswith("ESC_TELEMETRY"):
            out.append(msg)
    return out


# ------------------------------------------------------------------------------ esc_layout


def test_esc_long_names_rotors_and_leaves_out_cells_that_are_not_samples() -> None:
    t = np.array([10, 20], dtype=np.int64)
    rpm = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]])
    long = esc_long(t, {"rpm": rpm}, rotors=(5, 6, 7, 8), present=[[True, True, False, False]])
    np.testing.assert_array_equal(long["t"], [10, 10, 20, 20])
    np.testing.assert_array_equal(long["rotor"], [5, 6, 5, 6])
    np.testing.assert_array_equal(long["rpm"], [1.0, 2.0, 5.0, 6.0])
    assert long["t"].dtype == np.int64  # stamps keep their unit and dtype
    with pytest.raises(ValueError, match=r"must be \(2, 3\)"):
        esc_long(t, {"rpm": rpm}, rotors=(1, 2, 3))


def test_esc_sorted_orders_by_stamp_then_rotor_keeping_repeats_in_order() -> None:
    first = {"t": np.array([20, 10]), "rotor": np.array([1, 2]), "v": np.array([1.0, 2.0])}
    second = {"t": np.array([10, 20, 20]), "rotor": np.array([1, 1, 5]), "v": [3.0, 4.0, 5.0]}
    rows = esc_sorted(first, second)
    np.testing.assert_array_equal(rows["t"], [10, 10, 20, 20, 20])
    np.testing.assert_array_equal(rows["rotor"], [1, 2, 1, 1, 5])
    np.testing.assert_array_equal(rows["v"], [3.0, 2.0, 1.0, 4.0, 5.0])  # (20, 1): 1 then 4
    with pytest.raises(ValueError, match="disagree"):
        esc_sorted(first, {"t": [1], "rotor": [1]})


def test_reader_frame_is_the_declared_table_with_t_ns() -> None:
    frame = reader_frame(
        "esc",
        {"t_ns": [5, 6], "rotor": [1.0, 2.0], "speed": [1, 2], "voltage": [0.0, 0.0],
         "current": [0.0, 0.0], "temperature": [0.0, 0.0]},
    )  # fmt: skip
    assert list(frame.columns) == ["t_ns", "rotor", "speed", "voltage", "current", "temperature"]
    assert frame["t_ns"].dtype == np.int64 and frame["rotor"].dtype == np.int64
    assert frame["speed"].dtype == np.float64
    check_table("esc", frame.rename(columns={"t_ns": "t"}).astype({"t": np.float64}))
    with pytest.raises(TableSchemaError, match="missing column temperature"):
        reader_frame("esc", {"t_ns": [], "rotor": [], "speed": [], "voltage": [], "current": []})


# ------------------------------------------------------------------------------ tlog writer


def test_tlog_writer_sends_one_message_pair_per_stamp_with_gaps_as_zeros(tmp_path: Path) -> None:
    # Stamp 0.01 s: rotors 1, 2, 5; 0.02 s: rotor 2 only; 0.03 s: all six. Rows out of order.
    rows = [(0.02, 2, 200.0), (0.01, 5, 500.0), (0.01, 1, 100.0), (0.01, 2, 150.0)]
    rows += [(0.03, r, 10.0 * r) for r in range(1, 7)]
    path = tmp_path / "esc.tlog"
    write_run_tlog(path, {"esc": _esc(rows)}, start_ns=START_NS, fc_offset_s=1.0, fc_drift_ppm=0)
    messages = _esc_messages(path)
    low = [m for m in messages if m.get_type() == "ESC_TELEMETRY_1_TO_4"]
    high = [m for m in messages if m.get_type() == "ESC_TELEMETRY_5_TO_8"]
    assert len(low) == len(high) == 3  # three distinct stamps
    assert [list(m.rpm) for m in low] == [
        [rpm(100.0), rpm(150.0), 0, 0],
        [0, rpm(200.0), 0, 0],
        [rpm(10.0), rpm(20.0), rpm(30.0), rpm(40.0)],
    ]
    assert [list(m.rpm) for m in high] == [
        [rpm(500.0), 0, 0, 0],
        [0, 0, 0, 0],
        [rpm(50.0), rpm(60.0), 0, 0],
    ]
    assert list(low[0].voltage) == [1510, 1520, 0, 0]  # centivolt; rotor 3: no sample
    # The count runs for every rotor the table has at all; ESCs 7 and 8 never report.
    assert [list(m.count) for m in high] == [[1, 1, 0, 0], [2, 2, 0, 0], [3, 3, 0, 0]]
    # Read back: rotors 1-4 for every message, 5 and 6 because they report; gaps read as 0 rad/s.
    esc = read_tlog(path, Provenance())["esc"]
    assert len(esc) == 3 * 6
    np.testing.assert_array_equal(esc["rotor"], np.tile(np.arange(1, 7), 3))
    assert esc["t_ns"].is_monotonic_increasing


def test_tlog_writer_leaves_out_the_second_message_without_rotors_5_to_8(tmp_path: Path) -> None:
    rows = [(0.01 * k, r, 300.0) for k in range(1, 4) for r in (1, 2, 3, 4)]
    path = tmp_path / "quad.tlog"
    write_run_tlog(path, {"esc": _esc(rows)}, start_ns=START_NS, fc_offset_s=1.0, fc_drift_ppm=0)
    kinds = {m.get_type() for m in _esc_messages(path)}
    assert kinds == {"ESC_TELEMETRY_1_TO_4"}
    esc = read_tlog(path, Provenance())["esc"]
    assert sorted(set(esc["rotor"])) == [1, 2, 3, 4] and len(esc) == 12


def test_tlog_writer_refuses_rotor_numbers_the_table_does_not_declare(tmp_path: Path) -> None:
    rows = [(0.01, r, 300.0) for r in range(1, 8)]
    with pytest.raises(ValueError, match=r"rotor numbers must be 1\.\.6, got 1\.\.7"):
        write_run_tlog(
            tmp_path / "x.tlog", {"esc": _esc(rows)}, start_ns=START_NS, fc_offset_s=1.0,
            fc_drift_ppm=0,
        )  # fmt: skip


# ------------------------------------------------------------------------------ readers


def _telemetry(recv_ns: int, rpm: tuple[int, ...], count: tuple[int, ...]) -> tuple[object, ...]:
    """A message as _tlog_row keeps it; a slot that counts reports 16 V, 2.5 A, 41 °C."""
    on = [bool(c) for c in count]
    volt, amp, temp = (tuple(v if o else 0 for o in on) for v in (1600, 250, 41))
    return (recv_ns, rpm, volt, amp, temp, count)


def test_tlog_reader_keeps_rotors_5_to_8_only_when_they_report() -> None:
    rows: dict[str, list[tuple[object, ...]]] = {
        "ESC_TELEMETRY_1_TO_4": [
            _telemetry(2_000, (60, 120, 0, 0), (1, 1, 1, 1)),
            _telemetry(1_000, (30, 0, 0, 0), (2, 2, 2, 2)),
        ],
        # Slot 5 reports in one message only, slot 6 in the other; 7 and 8 are padding.
        "ESC_TELEMETRY_5_TO_8": [
            _telemetry(1_000, (600, 0, 0, 0), (1, 0, 0, 0)),
            _telemetry(2_000, (0, 900, 0, 0), (0, 1, 0, 0)),
        ],
    }
    prov = Provenance()
    esc = mavlink_reader._tlog_tables(Path("x.tlog"), rows, [], prov)["esc"]  # type: ignore[arg-type]
    assert list(esc.columns) == ["t_ns", "rotor", "speed", "voltage", "current", "temperature"]
    np.testing.assert_array_equal(esc["t_ns"], [1_000] * 6 + [2_000] * 6)  # log time: recv
    np.testing.assert_array_equal(esc["rotor"], [1, 2, 3, 4, 5, 6] * 2)
    np.testing.assert_allclose(
        esc["speed"] / RAD_S_PER_RPM, [30, 0, 0, 0, 600, 0, 60, 120, 0, 0, 0, 900]
    )
    np.testing.assert_allclose(esc["voltage"], [16.0] * 5 + [0.0] + [16.0] * 4 + [0.0, 16.0])
    np.testing.assert_allclose(esc["current"], esc["voltage"] / 6.4)
    assert prov.repairs["esc.stamp_from_log_time"] == 4


def test_ulog_esc_rows_only_below_esc_count_in_stamp_order() -> None:
    data = {
        "timestamp": np.array([3_000, 1_000, 2_000], dtype=np.uint64),  # µs, out of order
        "esc_count": np.array([2, 3, 0], dtype=np.uint8),
    }
    for i in range(3):
        data[f"esc[{i}].esc_rpm"] = np.array([100, 200, 300], dtype=np.int32) * (i + 1)
        data[f"esc[{i}].esc_voltage"] = np.full(3, 15.5, dtype=np.float32)
        data[f"esc[{i}].esc_current"] = np.full(3, 1.5, dtype=np.float32)
    # esc_temperature missing (a damaged format section): NaN, not a crash.
    esc = ulog_reader._esc(data)
    assert esc is not None
    np.testing.assert_array_equal(esc["t_ns"], [1_000_000] * 3 + [3_000_000] * 2)
    np.testing.assert_array_equal(esc["rotor"], [1, 2, 3, 1, 2])
    np.testing.assert_allclose(esc["speed"] / RAD_S_PER_RPM, [200, 400, 600, 100, 200])
    assert esc["temperature"].isna().all() and (esc["voltage"] == 15.5).all()
    assert ulog_reader._esc({"timestamp": np.array([1]), "esc_count": np.array([0])}) is None


def test_real_ulog_esc_status_is_the_declared_table() -> None:
    path = REAL / "SITL-pyulog-px4events-escstatus.ulg"
    if not path.exists():
        pytest.skip("real log not available")
    esc = ulog_reader.read_ulog(path, Provenance())["esc"]
    check_table("esc", esc.rename(columns={"t_ns": "t"}).astype({"t": np.float64}))
    assert sorted(set(esc["rotor"])) == [1, 2, 3, 4, 5, 6]
    order = np.lexsort((esc["rotor"].to_numpy(), esc["t_ns"].to_numpy()))
    np.testing.assert_array_equal(order, np.arange(len(esc)))


# ------------------------------------------------------------------------------ replay output


def test_replay_controller_table_is_the_declared_table() -> None:
    from fahex_analysis.cli.replay import controller_table
    from fahex_analysis.ingest.load import load_flightlog
    from fahex_analysis.replay.engine import replay

    log = load_flightlog(
        ROOT / "data" / "samples" / "exp2_indi_nominal_run01.mcap", use_cache=False
    )
    result = replay(log, "indi")
    frame = controller_table(result, result.controllers[0])
    check_table("controller", frame)
    assert (frame["controller"] == "indi").all() and len(frame) == len(result.t)
    np.testing.assert_array_equal(frame["w_cmd_3"], result.controllers[0].output.w_cmd[:, 2])
