# ruff: noqa: E501  (the LaTeX and HTML templates below keep one table row per line)
"""The identification report: identified vs nominal model, intervals, and GEO's hover bias.

``write_identification_report(result, config, out_dir)`` writes ``identification.csv`` (one row
per parameter, the columns of ``Identification.to_pandas``), ``identification.tex`` (a standalone
LaTeX document, booktabs) and ``index.html``, staged and swapped into place like a report folder.
``hover_bias(plant, model, gains)`` is GEO's steady hover offset when its model differs from the
vehicle: docs/identification.md#hover-bias gives the derivation.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
from markupsafe import Markup
from numpy.typing import NDArray

import fahex_analysis
from fahex_analysis.control.params import Gains, default_params
from fahex_analysis.replay.identify_model import (
    Identification,
    full_model,
    identified_config,
)
from fahex_analysis.report.tables import html_environment, latex_escape, tex_environment
from fahex_analysis.vehicle import ControlModel, G, VehicleConfig, control_model

Array = NDArray[np.float64]

CSV_NAME, TEX_NAME, HTML_NAME = "identification.csv", "identification.tex", "index.html"
CSV_COLUMNS = ("name", "value", "low", "high", "nominal", "identifiable", "why", "unit")


class _Display(NamedTuple):
    tex: str  # LaTeX (trusted: written here)
    html: str
    unit_tex: str
    unit_html: str
    scale: float  # SI → shown unit
    decimals: int
    relative: bool  # change shown in % of nominal (else in the shown unit)


def _display(name: str) -> _Display:
    """How a parameter is shown (label, unit, scale, decimals)."""
    if name.startswith("cf_"):
        i = name[3:]
        return _Display(
            f"$c_{{f,{i}}}$", f"c_f,{i}", r"$10^{-6}$\,N\,s$^2$/rad$^2$", "10⁻⁶ N s²/rad²",
            1e6, 4, True,
        )  # fmt: skip
    if name == "ctau_over_cf":
        return _Display(r"$c_\tau/c_f$", "c_τ/c_f", "mm", "mm", 1e3, 3, True)
    if name.startswith("com_"):
        a = name[-1]
        return _Display(f"CoM offset ${a}$", f"CoM offset {a}", "mm", "mm", 1e3, 3, False)
    if name.startswith("inertia_"):
        a = name[-2:]
        return _Display(
            f"$J_{{{a}}}$", f"J_{a}", r"$10^{-3}$\,kg\,m$^2$", "10⁻³ kg m²", 1e3, 3, True
        )
    if name.startswith("drag_"):
        a = name[-1]
        return _Display(f"Drag $D_{a}$", f"Drag D_{a}", r"N/(m/s)$^2$", "N/(m/s)²", 1.0, 4, True)
    if name == "motor_time_constant":
        return _Display(r"Rotor $\tau$", "Rotor τ", "ms", "ms", 1e3, 3, True)
    label = {
        "latency_esc": ("ESC latency", "ESC latency"),
        "latency_pose": ("Motion-capture latency", "Motion-capture latency"),
        "command_dead_time": ("Command dead time", "Command dead time"),
    }[name]
    return _Display(latex_escape(label[0]), label[1], "ms", "ms", 1e3, 3, False)


class ParameterRow(NamedTuple):
    """One parameter as shown: label, unit, nominal, value, interval, change, identifiable, why."""

    name: str
    label_tex: Markup
    label_html: str
    unit_tex: Markup
    unit_html: str
    nominal: str
    value: str
    interval: str
    change: str
    identifiable: bool
    why: str


def _fmt(value: float, decimals: int) -> str:
    if not math.isfinite(value):
        return "--"
    text = f"{value:.{decimals}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def parameter_rows(result: Identification) -> list[ParameterRow]:
    """The rows of the identified-vs-nominal table, in the result's order."""
    rows = []
    for p in result.parameters:
        d = _display(p.name)
        if not p.identifiable:
            change = "--"
        elif d.relative and p.nominal != 0:
            change = f"{_fmt(100 * (p.value / p.nominal - 1), 2)} %"
        else:
            change = _fmt(d.scale * (p.value - p.nominal), d.decimals)
        interval = (
            f"[{_fmt(d.scale * p.low, d.decimals)}, {_fmt(d.scale * p.high, d.decimals)}]"
            if p.identifiable
            else "--"
        )
        rows.append(
            ParameterRow(
                p.name, Markup(d.tex), d.html, Markup(d.unit_tex), d.unit_html,
                _fmt(d.scale * p.nominal, d.decimals), _fmt(d.scale * p.value, d.decimals),
                interval, change, p.identifiable, p.why,
            )
        )  # fmt: skip
    return rows


class HoverBias(NamedTuple):
    """GEO's steady hover offset: the vehicle against the reference, level hover, zero yaw."""

    model: str  # which model GEO uses
    tilt_deg: float  # angle of the body z axis from the reference's
    roll_deg: float  # attitude error, body axes (vehicle relative to the reference)
    pitch_deg: float
    yaw_deg: float
    altitude_offset_m: float  # p_z − p_ref,z (positive: above the setpoint)
    horizontal_offset_m: float  # |p_xy − p_ref,xy|


def hover_bias(
    plant: ControlModel, model: ControlModel, gains: Gains, label: str = ""
) -> HoverBias:
    """GEO's steady hover offset flying ``plant`` with ``model`` in its inversion.

    In steady level hover (ω = v = 0, references at rest) GEO asks for the wrench
    w_d = [m̂ Rᵀ(K_p e_p + g e3); Ĵ K_q e_R] and gets F_B u = F_B F̂_B⁻¹ w_d; equilibrium needs
    [m g Rᵀ e3; 0], so w_d = (F_B F̂_B⁻¹)⁻¹ [m g Rᵀ e3; 0], solved for e_p, e_R with R = R(q),
    q = q_ref ⊗ Exp(e_R)⁻¹ by fixed-point iteration (docs/identification.md#hover-bias).
    """
    from scipy.spatial.transform import Rotation

    mix = plant.f_b @ model.f_b_inv  # the wrench GEO gets per wrench it asks for
    inv = np.linalg.inv(mix)
    j_hat = np.asarray(model.inertia_kg_m2)
    rot = np.eye(3)
    e_r = np.zeros(3)
    e_p = np.zeros(3)
    for _ in range(20):  # converges in a few steps: the offsets are small
        need = np.concatenate((plant.mass_kg * G * rot.T @ np.array([0.0, 0.0, 1.0]), np.zeros(3)))
        w_d = inv @ need
        e_r_new = np.linalg.solve(j_hat, w_d[3:]) / gains.k_q
        e_p = (rot @ w_d[:3] / model.mass_kg - np.array([0.0, 0.0, G])) / gains.k_p
        # e_R = 2 vec(q⁻¹ ⊗ q_ref) → the vehicle is the reference rotated by −e_R (as a vector).
        half = np.clip(np.linalg.norm(e_r_new) / 2, 0.0, 1.0)
        axis_angle = (
            -e_r_new / np.linalg.norm(e_r_new) * 2 * math.asin(half) if half > 0 else np.zeros(3)
        )
        rot = Rotation.from_rotvec(axis_angle).as_matrix()
        done = np.allclose(e_r_new, e_r, rtol=0, atol=1e-12)
        e_r = e_r_new
        if done:
            break
    offset = -e_p
    roll, pitch, yaw = np.degrees(-e_r)
    tilt = math.degrees(math.acos(float(np.clip(rot[2, 2], -1.0, 1.0))))
    return HoverBias(
        label, tilt, float(roll), float(pitch), float(yaw), float(offset[2]),
        float(np.hypot(offset[0], offset[1])),
    )  # fmt: skip


def hover_biases(config: VehicleConfig, result: Identification) -> tuple[HoverBias, ...]:
    """GEO's predicted hover offset on the identified vehicle, per model GEO could use.

    The nominal model (``config``, as flown), the identified common model (``--config
    VEHICLE.toml``: mean c_f, no CoM offset) and the whole identified model (``fahex-replay
    --model``), whose offset is zero by construction.
    """
    vehicle = identified_config(config, result)
    plant = full_model(vehicle)
    gains = default_params("geo", config).gains
    return (
        hover_bias(plant, control_model(config), gains, "nominal model"),
        hover_bias(plant, control_model(vehicle), gains, "identified common model (--config)"),
        hover_bias(plant, full_model(vehicle), gains, "whole identified model (--model)"),
    )


_TEX = r"""\documentclass[10pt]{article}
\usepackage[utf8]{inputenc}
\usepackage[a4paper,landscape,margin=0.6in]{geometry}
\usepackage{booktabs}
\usepackage{longtable}
\usepackage{array}
\begin{document}
\section*{Vehicle identification}
Generated by fahex-analysis \VAR{version} from \VAR{logs}. Method: \VAR{method}. Mass taken as
weighed: \VAR{mass} kg. Residual RMS: force \VAR{rms_f} N, torque \VAR{rms_t} N\,m, rotor
\VAR{rms_w} rad/s over \VAR{samples} samples (\VAR{excluded} s excluded for known loads).
Parameters the logs do not identify keep their nominal value (docs/identification.md).

\footnotesize
\begin{longtable}{lllllllp{9cm}}
\toprule
Parameter & Unit & Nominal & Identified & 95 \% interval & Change & Identified? & Why \\
\midrule
\endhead
\BLOCK{for r in rows}
\VAR{r.label_tex} & \VAR{r.unit_tex} & \VAR{r.nominal} & \VAR{r.value} & \VAR{r.interval} & \VAR{r.change} & \VAR{'yes' if r.identifiable else 'no'} & \VAR{r.why} \\
\BLOCK{endfor}
\bottomrule
\end{longtable}

\normalsize
\subsection*{GEO's hover bias}
GEO's steady offset in level hover on the identified vehicle, predicted from its inversion and
gains ($K_p$ = \VAR{k_p}\,s$^{-2}$, $K_q$ = \VAR{k_q}\,s$^{-2}$): the model GEO uses is the row.

\begin{tabular}{lrrrrr}
\toprule
GEO's model & Tilt [deg] & Roll [deg] & Pitch [deg] & Altitude offset [mm] & Horizontal offset [mm] \\
\midrule
\BLOCK{for b in biases}
\VAR{b.model} & \VAR{fmt(b.tilt_deg, 3)} & \VAR{fmt(b.roll_deg, 3)} & \VAR{fmt(b.pitch_deg, 3)} & \VAR{fmt(1e3 * b.altitude_offset_m, 2)} & \VAR{fmt(1e3 * b.horizontal_offset_m, 2)} \\
\BLOCK{endfor}
\bottomrule
\end{tabular}
\end{document}
"""

_HTML = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>Vehicle identification</title>
<style>
body { font-family: sans-serif; max-width: 75em; margin: 2em auto; line-height: 1.4; }
table { border-collapse: collapse; margin: 1.5em 0; }
th, td { padding: .2em .7em; text-align: right; vertical-align: top; }
thead th { border-bottom: 1px solid #000; }
tbody th, td.why { text-align: left; font-weight: normal; }
td.why { max-width: 35em; }
</style>
</head>
<body>
<h1>Vehicle identification</h1>
<p>Generated by fahex-analysis {{ version }} from {{ logs }}. Method: {{ method }}. Mass taken as
weighed: {{ mass }} kg. Residual RMS: force {{ rms_f }} N, torque {{ rms_t }} N·m, rotor
{{ rms_w }} rad/s over {{ samples }} samples ({{ excluded }} s excluded for known loads).
Parameters the logs do not identify keep their nominal value. The numbers are in
identification.csv.</p>
<table id="parameters">
<caption>Identified vs nominal model, 95 % intervals</caption>
<thead><tr><th>Parameter</th><th>Unit</th><th>Nominal</th><th>Identified</th><th>95 % interval</th>
<th>Change</th><th>Identified?</th><th>Why</th></tr></thead>
<tbody>
{% for r in rows %}
<tr><th>{{ r.label_html }}</th><td>{{ r.unit_html }}</td><td>{{ r.nominal }}</td><td>{{ r.value }}</td><td>{{ r.interval }}</td><td>{{ r.change }}</td><td>{{ 'yes' if r.identifiable else 'no' }}</td><td class="why">{{ r.why }}</td></tr>
{% endfor %}
</tbody>
</table>
<h2>GEO's hover bias</h2>
<p>GEO's steady offset in level hover on the identified vehicle, predicted from its inversion and
gains (K_p = {{ k_p }} 1/s², K_q = {{ k_q }} 1/s²); the model GEO uses is the row.</p>
<table id="hover-bias">
<thead><tr><th>GEO's model</th><th>Tilt [deg]</th><th>Roll [deg]</th><th>Pitch [deg]</th>
<th>Altitude offset [mm]</th><th>Horizontal offset [mm]</th></tr></thead>
<tbody>
{% for b in biases %}
<tr><th>{{ b.model }}</th><td>{{ fmt(b.tilt_deg, 3) }}</td><td>{{ fmt(b.roll_deg, 3) }}</td><td>{{ fmt(b.pitch_deg, 3) }}</td><td>{{ fmt(1e3 * b.altitude_offset_m, 2) }}</td><td>{{ fmt(1e3 * b.horizontal_offset_m, 2) }}</td></tr>
{% endfor %}
</tbody>
</table>
</body>
</html>
"""


def _context(result: Identification, config: VehicleConfig) -> dict[str, object]:
    gains = default_params("geo", config).gains
    return {
        "version": fahex_analysis.__version__,
        "logs": ", ".join(result.logs),
        "method": result.method,
        "mass": f"{result.mass_kg:.4g}",
        "rms_f": f"{result.residual_rms_force_n:.3g}",
        "rms_t": f"{result.residual_rms_torque_nm:.3g}",
        "rms_w": f"{result.residual_rms_rotor_rad_s:.3g}",
        "samples": result.samples,
        "excluded": f"{result.excluded_s:.1f}",
        "rows": parameter_rows(result),
        "biases": hover_biases(config, result),
        "k_p": f"{gains.k_p:g}",
        "k_q": f"{gains.k_q:g}",
        "fmt": _fmt,
    }


def render_identification_tex(result: Identification, config: VehicleConfig) -> str:
    """A standalone LaTeX document: the parameter table and GEO's hover bias (booktabs)."""
    return tex_environment().from_string(_TEX).render(**_context(result, config))


def render_identification_html(result: Identification, config: VehicleConfig) -> str:
    """A standalone HTML page with the same content (all text escaped)."""
    return html_environment().from_string(_HTML).render(**_context(result, config))


def write_identification_csv(result: Identification, path: Path) -> Path:
    """identification.csv: ``CSV_COLUMNS``, round-trip floats, NaN as an empty cell."""
    from fahex_analysis.report.outputs import csv_text, format_float

    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(CSV_COLUMNS)
        for p in result.parameters:
            writer.writerow(
                [
                    csv_text(p.name),
                    *(
                        format_float(v if math.isfinite(v) else None)
                        for v in (p.value, p.low, p.high, p.nominal)
                    ),
                    "true" if p.identifiable else "false",
                    csv_text(p.why),
                    csv_text(p.unit),
                ]
            )
    return path


def write_identification_report(
    result: Identification, config: VehicleConfig, out_dir: Path
) -> Path:
    """Write identification.csv, .tex and index.html to ``out_dir`` (staged, swapped in)."""
    from fahex_analysis.report.outputs import staged_report

    out_dir = Path(out_dir).absolute()
    tex = render_identification_tex(result, config)
    html = render_identification_html(result, config)
    with staged_report(out_dir) as staging:
        write_identification_csv(result, staging / CSV_NAME)
        (staging / TEX_NAME).write_text(tex, encoding="utf-8")
        (staging / HTML_NAME).write_text(html, encoding="utf-8")
    return out_dir
