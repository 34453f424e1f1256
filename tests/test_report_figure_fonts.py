"""The report's cut font: text stays embedded TrueType, pixels and files stay the same.

``save_figure`` sets figure text in a copy of DejaVu Sans cut to the glyphs figures use and holds
the ticks fixed for its two draws (both for speed, ``benchmarks/bench_figures.py``). These tests
pin what that must not change: the PNG is pixel-identical to the previous save path in the full
faces, the PDF embeds its fonts as Type 42 (no Type 3, which IEEE PDF eXpress rejects), a glyph
outside the cut falls back to the full face, and two saves are byte-identical.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
from figure_styles import full_faces

from fahex_analysis.report import figures as figs


def _wrench(title: str) -> figs.Figure:
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 6.0, 1.0 / 500.0)
    w = pd.DataFrame(
        rng.normal(0.0, 0.1, (t.size, 6)), columns=["fx", "fy", "fz", "mx", "my", "mz"]
    )
    return figs.figure_disturbance(w.assign(t=t), [("load", 1.0, 3.0)], title=title)


def _previous_save(fig: figs.Figure, png: Path) -> None:
    """The save path before the cut font and fixed ticks: one layout, then the PNG."""
    with figs._style():
        figs._lay_out(fig, 100)
        fig.set_layout_engine(None)
        fig.savefig(png, format="png", dpi=100, metadata={"Software": None})


def _pixels(png: Path) -> np.ndarray:
    import matplotlib.image

    return np.asarray(matplotlib.image.imread(png))


def test_cut_font_and_fixed_ticks_change_no_pixel(tmp_path: Path) -> None:
    title = "exp2_indi_nominal_01 ±0.5 N·m, 8°"  # non-ASCII glyphs of the cut
    with full_faces():
        _previous_save(_wrench(title), tmp_path / "before.png")
    figs.save_figure(_wrench(title), tmp_path, "now", dpi=100)
    np.testing.assert_array_equal(_pixels(tmp_path / "before.png"), _pixels(tmp_path / "now.png"))


def _fonts(pdf: Path) -> list[str]:
    return sorted(set(re.findall(rb"/BaseFont /([A-Za-z0-9+\-]+)", pdf.read_bytes())), key=str)


def test_pdf_embeds_truetype_from_the_cut_and_is_deterministic(tmp_path: Path) -> None:
    first = figs.save_figure(_wrench("run 1"), tmp_path / "a", "fig")
    second = figs.save_figure(_wrench("run 1"), tmp_path / "b", "fig")
    for one, two in zip(first, second, strict=True):
        assert one.read_bytes() == two.read_bytes(), f"{one.name} differs between two saves"
    data = first[0].read_bytes()
    assert b"/Type3" not in data and b"/FontFile2" in data and b"/CIDFontType2" in data
    assert all(name.endswith(b"+DejaVuSans") for name in _fonts(first[0]))
    from matplotlib import font_manager

    with figs._style():
        path = font_manager.findfont(font_manager.FontProperties(family=figs.REPORT_FONT_FAMILY))
    assert "fahex-report-fonts" in path and Path(path).stat().st_size < 200_000


def test_a_glyph_outside_the_cut_falls_back_to_the_full_face(tmp_path: Path) -> None:
    pdf, png = figs.save_figure(_wrench("run € 1"), tmp_path, "euro", dpi=100)  # € is not cut
    assert b"/Type3" not in pdf.read_bytes() and len(_fonts(pdf)) >= 2
    with full_faces():
        _previous_save(_wrench("run € 1"), tmp_path / "before.png")
    np.testing.assert_array_equal(_pixels(tmp_path / "before.png"), _pixels(png))


def test_the_cut_is_the_same_file_each_time(tmp_path: Path) -> None:
    from matplotlib import font_manager

    source = Path(font_manager.findfont(font_manager.FontProperties(family="DejaVu Sans")))
    a = figs._subset_font(source, "", tmp_path / "a")
    b = figs._subset_font(source, "", tmp_path / "b")
    assert a.name == b.name and a.read_bytes() == b.read_bytes()
    assert a.stat().st_size < source.stat().st_size / 4
