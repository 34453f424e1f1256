"""Report figures: RunSeries from a FlightLog, representative run, figures, deterministic files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from fahex_analysis.errors import ConfigError, EmptyWindowError, MissingSignalError
from fahex_analysis.flightlog import CONTROLLER_COLUMNS, FlightLog, Provenance, RunId
from fahex_analysis.report import figures as figs
from fahex_analysis.report.figures import RunSeries
from fahex_analysis.sources import LogFormat, Source


def quat_wxyz(roll_deg: np.ndarray, pitch_deg: np.ndarray, yaw_deg: np.ndarray) -> np.ndarray:
    xyzw = Rotation.from_euler(
        "ZYX", np.column_stack([yaw_deg, pitch_deg, roll_deg]), degrees=True
    ).as_quat()
    return np.column_stack([xyzw[:, 3], xyzw[:, :3]])


def synthetic_log(run: RunId | None = None, duration_s: float = 4.0) -> FlightLog:
    """Vicon at 250 Hz, controller at 100 Hz (+8° roll step at 1 s), ESC at 500 Hz."""
    run = run or RunId("exp1", "geo", "nominal", 3)
    t_pose = np.arange(0.0, duration_s, 1 / 250)
    roll = np.where(t_pose >= 1.0, 8.0 * (1 - np.exp(-(t_pose - 1.0) / 0.1)), 0.0)
    q = quat_wxyz(roll - 0.0, np.full_like(t_pose, 1.0), np.zeros_like(t_pose))
    pose = pd.DataFrame(
        {
            "t": t_pose,
            "x": 0.01,
            "y": -0.02,
            "z": 1.0 + 0.001 * np.sin(t_pose),
            "qw": q[:, 0],
            "qx": q[:, 1],
            "qy": q[:, 2],
            "qz": q[:, 3],
        }
    )
    t_ctrl = np.arange(0.006, duration_s, 0.01)  # first tick after the first pose samples
    roll_ref = np.where(t_ctrl >= 1.0, 8.0, 0.0)
    qr = quat_wxyz(roll_ref, np.zeros_like(t_ctrl), np.zeros_like(t_ctrl))
    ctrl = pd.DataFrame({c: np.zeros_like(t_ctrl) for c in CONTROLLER_COLUMNS})
    ctrl["t"] = t_ctrl
    ctrl["controller"] = run.controller
    ctrl["p_ref_z"] = 1.0
    ctrl[["q_ref_w", "q_ref_x", "q_ref_y", "q_ref_z"]] = qr
    t_esc = np.arange(0.0, duration_s, 1 / 500)
    esc = pd.DataFrame(
        {
            "t": np.repeat(t_esc, 6),
            "rotor": np.tile(np.arange(1, 7), t_esc.size),
            "speed": np.tile(np.arange(1, 7) * 100.0, t_esc.size) + np.repeat(t_esc, 6),
            "voltage": 16.0,
            "current": 5.0,
            "temperature": 30.0,
        }
    )
    prov = Provenance(sources=[Source(Path(f"/logs/{run.stem}.mcap"), LogFormat.MCAP, 1, "00")])
    return FlightLog({"pose": pose, "controller": ctrl, "esc": esc}, run, prov)


def test_run_series_joins_reference_as_of_and_computes_errors() -> None:
    s = figs.run_series_from_flightlog(synthetic_log())
    # pose samples at 0 and 0.004 s precede the first controller tick (0.006 s) and are dropped
    assert s.t_s[0] == pytest.approx(0.008)
    assert s.t_s.size == 1000 - 2
    # e_p = p_ref - p
    np.testing.assert_allclose(s.position_error_xyz_m[:, 0], -0.01)
    np.testing.assert_allclose(s.position_error_xyz_m[:, 1], 0.02)
    # reference held (not interpolated) at its latest tick at or before each sample
    k = int(np.searchsorted(s.t_s, 1.0))  # first pose sample at t >= 1.0 s: tick 0.996 s
    assert s.attitude_ref_rpy_deg[k, 0] == pytest.approx(0.0, abs=1e-9)
    assert s.attitude_ref_rpy_deg[k + 2, 0] == pytest.approx(8.0)  # t = 1.008 >= tick 1.006
    # measured roll/pitch; attitude error = ZYX angles of q_ref ⊗ q⁻¹ (ref 8°, measured ~8°,
    # pitch 1° measured vs 0° ref -> e_θ ≈ -1°)
    last = -1
    assert s.attitude_rpy_deg[last, 0] == pytest.approx(8.0, abs=1e-6)
    assert s.attitude_rpy_deg[last, 1] == pytest.approx(1.0, abs=1e-9)
    assert s.attitude_error_rpy_deg[last, 1] == pytest.approx(-1.0, abs=0.01)
    assert s.attitude_error_rpy_deg[last, 0] == pytest.approx(0.0, abs=0.01)
    # ESC long table pivoted to (M, 6), rotor order 1..6
    assert s.rotor_speed_rad_s.shape == (2000, 6)
    np.testing.assert_allclose(s.rotor_speed_rad_s[0], [100, 200, 300, 400, 500, 600])
    assert s.position_error_norm_m.shape == (998,)


def test_run_series_window_and_missing_signals() -> None:
    log = synthetic_log()
    s = figs.run_series_from_flightlog(log, t_start_s=1.0, t_end_s=2.0)
    assert s.t_s[0] >= 1.0 and s.t_s[-1] <= 2.0 and s.t_s.size == 251
    assert s.t_rotor_s[0] >= 1.0
    no_ctrl = FlightLog({"pose": log.pose}, log.run, log.provenance)
    no_ref = r"exp1_geo_nominal_run03\.mcap.*'controller or setpoint'"
    with pytest.raises(MissingSignalError, match=no_ref):
        figs.run_series_from_flightlog(no_ctrl)
    with pytest.raises(EmptyWindowError, match="inside the requested window"):
        figs.run_series_from_flightlog(log, t_start_s=100.0)


def test_representative_run_is_closest_to_median_lowest_index_on_ties() -> None:
    assert figs.representative_run({0: 1.0, 1: 2.0, 2: 30.0}) == 1
    # even count: median 2.5, runs 1 (2.0) and 2 (3.0) tie -> lowest index
    assert figs.representative_run({3: 4.0, 2: 3.0, 1: 2.0, 0: 1.0}) == 1
    assert figs.representative_run({5: float("nan"), 7: 0.2}) == 7
    with pytest.raises(EmptyWindowError):
        figs.representative_run({1: float("nan")})


def _series(case: tuple[str, str, str], seed: int) -> RunSeries:
    log = synthetic_log(RunId(case[0], case[1], case[2], seed))
    return figs.run_series_from_flightlog(log)


def exp_series() -> dict[tuple[str, str, str], RunSeries]:
    cases = [
        ("exp1", "geo", "nominal"),
        ("exp1", "indi", "nominal"),
        ("exp1", "geo", "cf0.5"),
        ("exp2", "geo", "nominal"),
        ("exp2", "indi", "nominal"),
        ("exp3", "geo", "nominal"),
        ("exp3", "indi", "gust"),
        ("exp4", "geo", "50hz"),
        ("exp4", "indi", "50hz"),
    ]
    return {c: _series(c, i) for i, c in enumerate(cases, start=1)}  # run numbers are ≥ 1


def test_paper_figures_have_their_layouts_and_sizes() -> None:
    series = exp_series()
    windows = {("exp1", "geo", "nominal"): [("roll", 0.9, 2.5), ("pitch", 2.5, 3.0)]}
    f1 = figs.figure_exp1(series, windows)
    assert len(f1.axes) == 16
    assert tuple(f1.get_size_inches()) == (figs.PAGE_WIDTH_IN, pytest.approx(6.2))
    zoom = f1.axes[12]  # row 4, column 1: zoom on the +8° step detected at 1.0 s
    assert zoom.get_xlim() == pytest.approx((1.0 - 0.25, 1.0 + 1.5), abs=0.011)
    # INDI cf0.5 absent: that column says so instead of being silently blank
    texts = [t.get_text() for t in f1.axes[15].texts]
    assert any("no data" in t for t in texts)
    assert len(figs.figure_exp2(series).axes) == 6
    assert len(figs.figure_exp3(series).axes) == 4
    f4 = figs.figure_exp4(series)
    assert len(f4.axes) == 3 and f4.get_size_inches()[0] == figs.COLUMN_WIDTH_IN
    assert len(f4.axes[0].lines) == 2  # GEO and INDI overlaid


def test_shading_colours_follow_the_paper() -> None:
    assert figs.window_color("roll") == "#f5d000"
    assert figs.window_color("Pitch+8") == "#4caf50"
    assert figs.window_color("yaw_step_2") == "#e53935"
    f = figs.figure_exp2(exp_series(), {("exp2", "geo", "nominal"): [("load", 1.0, 3.0)]})
    assert len(f.axes[0].patches) == 1  # one axvspan in the GEO attitude panel


def _w_cmd_frame(t: np.ndarray, offset: float) -> pd.DataFrame:
    data = {"t": t}
    for i in range(1, 7):
        data[f"w_cmd_{i}"] = 500.0 + 10.0 * i + offset * i
    return pd.DataFrame(data)


def test_replay_residual_titles_give_rms_per_rotor() -> None:
    t = np.arange(0.0, 1.0, 0.002)
    fig = figs.figure_replay_residual(
        _w_cmd_frame(t, 0.0), _w_cmd_frame(t, 0.5), title="exp1_geo_nominal_run03 $x"
    )
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[0] == "rotor 1: RMS residual 0.5 rad/s"
    assert titles[5] == "rotor 6: RMS residual 3 rad/s"
    with pytest.raises(ConfigError, match="w_cmd_6"):
        figs.figure_replay_residual(_w_cmd_frame(t, 0).drop(columns="w_cmd_6"), _w_cmd_frame(t, 0))


def test_disturbance_figure_draws_known_load_lines() -> None:
    t = np.arange(0.0, 5.0, 0.01)
    w = pd.DataFrame(
        {
            "t": t,
            "fx": np.where((t > 1) & (t < 3), -4.9, 0.0),
            "fy": 0.0,
            "fz": 0.0,
            "mx": 0.0,
            "my": 0.0,
            "mz": 0.0,
        }
    )
    fig = figs.figure_disturbance(w, [("load", 1.0, 3.0)])
    ref_lines = [ln for ln in fig.axes[0].lines if ln.get_linestyle() == ":"]
    assert sorted(float(ln.get_ydata()[0]) for ln in ref_lines) == [-4.905, 4.905]
    moment_refs = [ln for ln in fig.axes[1].lines if ln.get_linestyle() == ":"]
    assert sorted(float(ln.get_ydata()[0]) for ln in moment_refs) == [-0.638, 0.638]
    with pytest.raises(EmptyWindowError):
        figs.figure_disturbance(w.iloc[:0])


def test_saved_figures_are_nonempty_and_byte_identical(tmp_path: Path) -> None:
    outs = []
    for k in range(2):
        fig = figs.figure_exp1(exp_series(), {})
        outs.append(figs.save_figure(fig, tmp_path / str(k), "fig1_exp1"))
    (pdf_a, png_a), (pdf_b, png_b) = outs
    assert pdf_a.read_bytes()[:5] == b"%PDF-" and pdf_a.stat().st_size > 10_000
    assert png_a.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png_a.stat().st_size > 10_000
    assert pdf_a.read_bytes() == pdf_b.read_bytes()
    assert png_a.read_bytes() == png_b.read_bytes()
    assert b"CreationDate" not in pdf_a.read_bytes()


def test_import_and_drawing_leave_matplotlib_global_state_alone() -> None:
    # rcParams._get: reading rcParams["backend"] itself would resolve the backend via pyplot.
    code = (
        "import matplotlib, sys\n"
        "rc = matplotlib.rcParams\n"
        "snap = lambda: {k: repr(rc._get(k)) for k in rc}\n"
        "before = snap()\n"
        "import fahex_analysis.report.figures as f, fahex_analysis.report.outputs\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'\n"
        "assert snap() == before, 'rcParams changed by import'\n"
        "import numpy as np, pandas as pd\n"
        "t = np.arange(0, 1, 0.01)\n"
        "w = pd.DataFrame({'t': t, **{c: 0.0 * t for c in ['fx','fy','fz','mx','my','mz']}})\n"
        "f.figure_disturbance(w)\n"
        "assert snap() == before, 'rcParams changed by drawing'\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported by drawing'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr


def test_saving_a_figure_twice_gives_the_same_files_and_leaves_it_as_it_was(
    tmp_path: Path,
) -> None:
    # save_figure measures each text and ticks each axis once (instance attributes shadowing
    # matplotlib's methods while it saves) and records the PNG's draw for the PDF (the figure's
    # draw shadowed): none may stay behind, and a second save of the same figure object, laid
    # out again, writes the same bytes.
    from matplotlib.axis import Axis
    from matplotlib.text import Text

    from fahex_analysis.report import figure_memo

    # The methods shadowed exist (a matplotlib that renamed them would just save slower).
    assert callable(getattr(Text, figure_memo.TEXT_LAYOUT))
    assert all(callable(getattr(Axis, name)) for name in figure_memo.AXIS_METHODS)
    fig = figs.figure_exp2(exp_series())
    first = figs.save_figure(fig, tmp_path / "a", "fig2_exp2", dpi=80)
    assert fig.get_layout_engine() is not None
    assert "draw" not in vars(fig)
    assert not [t for t in fig.findobj(Text) if figure_memo.TEXT_LAYOUT in vars(t)]
    axes = [a for ax in fig.axes for a in (ax.xaxis, ax.yaxis)]
    assert not [a for a in axes if set(figure_memo.AXIS_METHODS) & set(vars(a))]
    renderer = fig.canvas.renderer  # type: ignore[attr-defined]  # the PNG draw's
    assert "draw_path" not in vars(renderer)
    assert vars(renderer)["draw_markers"] == renderer._renderer.draw_markers  # Agg's own
    # The canvas's own text memo (figure_memo.report_canvas_class), not the PNG's recorder.
    assert vars(renderer)["draw_text"].__qualname__.startswith("_laid_out_once")
    second = figs.save_figure(fig, tmp_path / "b", "fig2_exp2", dpi=80)
    for one, two in zip(first, second, strict=True):
        assert one.read_bytes() == two.read_bytes(), f"{one.name} differs between two saves"


def test_pdf_embeds_each_face_once(tmp_path: Path) -> None:
    # Tick labels' minus (U+2212) once made matplotlib start a second subset of the same face
    # (it sizes PDF subsets by ps.fonttype): a second fontTools pass and a second embedded font.
    t = np.arange(0.0, 2.0, 0.01)
    w = pd.DataFrame({"t": t, **{c: -np.sin(t) for c in ("fx", "fy", "fz", "mx", "my", "mz")}})
    fig = figs.figure_disturbance(w)
    pdf, _ = figs.save_figure(fig, tmp_path, "dist", dpi=50)
    assert any("−" in label.get_text() for label in fig.axes[0].get_yticklabels())
    assert pdf.read_bytes().count(b"/FontFile2") == 1
