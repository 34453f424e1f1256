"""The identification report: GEO's predicted hover bias matches a twin flight's; the folder
(identification.csv, .tex, index.html) is written atomically, escaped, and the LaTeX compiles."""

from __future__ import annotations

import csv
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fahex_analysis.control.params import default_params
from fahex_analysis.replay.identify_model import (
    PARAMETER_NAMES,
    UNITS,
    Identification,
    IdentifiedParameter,
    full_model,
    nominal_values,
)
from fahex_analysis.report.identification import (
    hover_bias,
    hover_biases,
    write_identification_report,
)
from fahex_analysis.sim.plant_draw import draw_plant
from fahex_analysis.vehicle import control_model, load_vehicle_config

HOVER_SEED = 1007  # a plant drawn within the declared bounds (sim/plant_draw.py)


def _twin_hover(seed: int) -> tuple[float, float]:
    """(tilt [deg], altitude offset [m]) of GEO, nominal model, hovering a drawn plant."""
    from scipy.spatial.transform import Rotation

    from fahex_analysis.sim.runner import simulate_batch
    from fahex_analysis.sim.scenario import make_spec

    spec = make_spec("exp4", "geo", "500hz", 1, duration_scale=0.35)
    plant = draw_plant(seed)
    result = simulate_batch([spec], plant.config, plant.sim)[0]
    truth, ctrl = result.tables["sim_state"], result.tables["controller"]
    t = truth["t"].to_numpy()
    late = t > t[-1] - 1.5  # the position loop (4 rad/s, critically damped) has settled
    z_ref = np.interp(t[late], ctrl["t"], ctrl["p_ref_z"])
    altitude = float(np.mean(truth["z"].to_numpy()[late] - z_ref))
    q = truth[["qx", "qy", "qz", "qw"]].to_numpy()[late]
    q_ref = ctrl[["q_ref_x", "q_ref_y", "q_ref_z", "q_ref_w"]].to_numpy()[-1]
    rel = Rotation.from_quat(q_ref).inv() * Rotation.from_quat(q)
    z_axis = rel.apply([0.0, 0.0, 1.0]).mean(axis=0)
    tilt = math.degrees(math.acos(z_axis[2] / np.linalg.norm(z_axis)))
    return tilt, altitude


def test_hover_bias_formula_matches_a_twin_flight() -> None:
    nominal = load_vehicle_config()
    plant = draw_plant(HOVER_SEED).config
    predicted = hover_bias(
        full_model(plant), control_model(nominal), default_params("geo", nominal).gains
    )
    tilt, altitude = _twin_hover(HOVER_SEED)
    # Sizeable offsets (so the check means something), predicted within 10 %.
    assert abs(predicted.altitude_offset_m) > 0.01 and predicted.tilt_deg > 0.2
    assert altitude == pytest.approx(predicted.altitude_offset_m, rel=0.1)
    assert tilt == pytest.approx(predicted.tilt_deg, rel=0.1)
    # With its own model GEO has no hover bias.
    own = hover_bias(full_model(plant), full_model(plant), default_params("geo", nominal).gains)
    assert abs(own.altitude_offset_m) < 1e-9 and own.tilt_deg < 1e-6


def _result(why: str = "identified: test") -> Identification:
    """An identification of the shipped config: c_f 5 % low on rotor 1, a CoM offset."""
    config = load_vehicle_config()
    nominal = nominal_values(config)
    params = []
    for name in PARAMETER_NAMES:
        value = nominal[name]
        if name == "cf_1":
            value *= 0.95
        if name == "com_x":
            value = 0.004
        ok = name not in ("ctau_over_cf", "drag_z")
        half = 0.01 * abs(value) + 1e-5
        params.append(
            IdentifiedParameter(
                name, value, value - half if ok else math.nan, value + half if ok else math.nan,
                nominal[name], ok, why if ok else "not identifiable: {x} & 100 % $", UNITS[name],
            )
        )  # fmt: skip
    return Identification(
        tuple(params), ("=cmd|' /A C:\\x_y#.mcap",), 0.02, 0.001, 0.5, 1000, 1.5,
        config.mass_kg, "test",
    )  # fmt: skip


def test_report_folder_is_complete_escaped_and_replaced_atomically(tmp_path: Path) -> None:
    config = load_vehicle_config()
    result = _result("identified: <b>50%</b> & {braces} _under_ #hash")
    out = tmp_path / "rep"
    write_identification_report(result, config, out)
    names = sorted(p.name for p in out.iterdir())
    assert names == [".fahex-report", "identification.csv", "identification.tex", "index.html"]
    rows = list(csv.DictReader((out / "identification.csv").open(encoding="utf-8")))
    assert [r["name"] for r in rows] == list(PARAMETER_NAMES)
    assert rows[0]["identifiable"] == "true" and rows[6]["low"] == ""  # NaN → empty
    html = (out / "index.html").read_text(encoding="utf-8")
    assert "&lt;b&gt;50%&lt;/b&gt;" in html and "<b>50%" not in html
    tex = (out / "identification.tex").read_text(encoding="utf-8")
    assert r"\{braces\}" in tex and r"\_under\_" in tex and r"\#hash" in tex
    assert "GEO's hover bias" in tex and "nominal model" in html
    nominal_bias, _, whole = hover_biases(config, result)
    assert nominal_bias.tilt_deg > 0.1 and abs(nominal_bias.altitude_offset_m) > 1e-3
    assert whole.tilt_deg < 1e-6  # the whole identified model removes it
    # A second write replaces the folder whole (no staging left beside it).
    write_identification_report(_result(), config, out)
    assert "50%" not in (out / "index.html").read_text(encoding="utf-8")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_cli_refuses_a_foreign_report_folder(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from fahex_analysis.cli.identify import main

    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    log = tmp_path / "x.mcap"
    log.write_bytes(b"")
    code = main([str(log), "--out", str(tmp_path / "v.toml"), "--report", str(foreign)])
    assert code == 2
    assert (foreign / "notes.txt").read_text() == "keep"
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not on PATH")
def test_identification_tex_compiles_standalone(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    write_identification_report(_result(), load_vehicle_config(), out)
    proc = subprocess.run(
        ["pdflatex", "-no-shell-escape", "-interaction=nonstopmode", "-halt-on-error",
         "identification.tex"],
        cwd=out, capture_output=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout.decode(errors="replace")[-2000:]
    assert (out / "identification.pdf").is_file()
