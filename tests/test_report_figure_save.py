"""How ``save_figure`` saves (issue 14, item 3): the same figure, with less of matplotlib's work.

- Ticks are made for the values in view only: the ticks drawn, their places and labels are
  matplotlib's own (``figure_memo``).
- The PDF is drawn from the PNG's draw (``figure_replay``): the same operators and paths as the
  PDF's own walk, each number within a few points (a text sits where the PNG measured it), and
  the PDF's own walk, byte for byte, when the draw made a call a replay does not carry.
- The canvas's renderer lays each text string out once: the pixels are matplotlib's own.
- The collector is paused while a figure is drawn or saved, and its state restored.

``tests/test_figure_lookalike.py`` compares the PNGs with the renderings before issue 14.
"""

from __future__ import annotations

import contextlib
import gc
import re
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.report import figure_memo
from fahex_analysis.report import figures as figs

DPI = 80  # the files' content does not depend on it here; small is fast


def _wrench(seconds: float = 6.0) -> pd.DataFrame:
    rng = np.random.default_rng(5)
    t = np.arange(0.0, seconds, 1.0 / 500.0)
    w = rng.normal(0.0, 0.1, (t.size, 6))
    w[(t > 1.0) & (t < 3.0), 2] -= 4.9
    return pd.DataFrame(w, columns=["fx", "fy", "fz", "mx", "my", "mz"]).assign(t=t)


def _figure() -> figs.Figure:
    return figs.figure_disturbance(_wrench(), [figs.Window("load", 1.0, 3.0)], title="run 1")


def _drawn_ticks(fig: figs.Figure) -> list[list[tuple[float, str]]]:
    return [
        [(float(tick.get_loc()), tick.label1.get_text()) for tick in axis._update_ticks()]
        for ax in fig.axes
        for axis in (ax.xaxis, ax.yaxis)
    ]


def test_ticks_are_made_for_the_values_in_view_and_drawn_as_matplotlib_draws_them() -> None:
    from matplotlib.axis import Axis

    mine, theirs = _figure(), _figure()
    with figs._style():
        with figure_memo.measured_once(mine):
            figs._lay_out(mine, DPI)
            drawn = _drawn_ticks(mine)
            made = sum(len(a.majorTicks) for ax in mine.axes for a in (ax.xaxis, ax.yaxis))
        figs._lay_out(theirs, DPI)
        assert drawn == _drawn_ticks(theirs)  # matplotlib's own _update_ticks
        assert all(drawn), "every axis draws ticks"
        for ax in theirs.axes:  # what matplotlib makes: one Tick per locator value
            for axis in (ax.xaxis, ax.yaxis):
                Axis.get_children(axis)
        made_by_matplotlib = sum(
            len(a.majorTicks) for ax in theirs.axes for a in (ax.xaxis, ax.yaxis)
        )
    assert made < made_by_matplotlib


def test_laying_each_text_out_once_changes_no_pixel(tmp_path: Path) -> None:
    import matplotlib.image
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    ours, theirs = _figure(), _figure()
    FigureCanvasAgg(theirs)  # matplotlib's own canvas and renderer
    with figs._style():
        ours.savefig(tmp_path / "ours.png", dpi=DPI)
        theirs.savefig(tmp_path / "theirs.png", dpi=DPI)
    assert "draw_text" in vars(ours.canvas.get_renderer())  # the memo was there
    np.testing.assert_array_equal(
        matplotlib.image.imread(tmp_path / "ours.png"),
        matplotlib.image.imread(tmp_path / "theirs.png"),
    )


def _page(pdf: Path) -> list[bytes]:
    """The page's content stream (the largest stream), one operator line per item."""
    streams = re.findall(rb"stream\n(.*?)\nendstream", pdf.read_bytes(), re.S)
    return zlib.decompress(max(streams, key=len)).split(b"\n")


_NUMBER = re.compile(rb"-?\d+(?:\.\d*)?")


def _deviation(a: list[bytes], b: list[bytes]) -> tuple[bool, float, int]:
    """(same operators line by line, largest number difference, lines differing)."""
    if len(a) != len(b):
        return False, float("inf"), abs(len(a) - len(b))
    worst, differing = 0.0, 0
    for one, two in zip(a, b, strict=True):
        if one == two:
            continue
        differing += 1
        if _NUMBER.sub(b"#", one) != _NUMBER.sub(b"#", two):
            return False, float("inf"), differing
        pairs = zip(_NUMBER.findall(one), _NUMBER.findall(two), strict=True)
        worst = max([worst, *(abs(float(x) - float(y)) for x, y in pairs)])
    return True, worst, differing


@contextlib.contextmanager
def _pdf_walked_as_before() -> Iterator[None]:
    """save_figure with the PDF drawn by its own walk over the artists (no replay)."""
    from fahex_analysis.report import figure_replay

    original = figure_replay.replayed

    @contextlib.contextmanager
    def walked(fig: figs.Figure, recording: figure_replay.Recording) -> Iterator[None]:
        recording.complete = False
        with original(fig, recording):
            yield

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(figs, "replayed", walked)
        yield


def test_replayed_pdf_has_the_operators_and_paths_of_the_pdfs_own_draw(tmp_path: Path) -> None:
    replayed = figs.save_figure(_figure(), tmp_path / "replayed", "fig", dpi=DPI)[0]
    with _pdf_walked_as_before():
        walked = figs.save_figure(_figure(), tmp_path / "walked", "fig", dpi=DPI)[0]
    a, b = _page(walked), _page(replayed)
    same_operators, worst, differing = _deviation(a, b)
    assert same_operators
    # Only text anchors move (measured as the PNG measures text): a few lines in a thousand,
    # by at most a few points; the data lines, grid, ticks and shading are the same bytes.
    assert 0 < differing < len(a) // 100
    assert worst < 3.0, f"a number moved by {worst:.2f} pt"
    again = figs.save_figure(_figure(), tmp_path / "again", "fig", dpi=DPI)[0]
    assert again.read_bytes() == replayed.read_bytes()


def test_a_draw_the_replay_cannot_carry_gives_the_pdf_its_own_draw(tmp_path: Path) -> None:
    # An image (imshow) is a call the recording does not carry: the PDF is walked, byte for
    # byte the file of the PDF's own walk.
    def with_image() -> figs.Figure:
        fig = _figure()
        fig.axes[0].imshow(np.eye(4), extent=(1.0, 2.0, -1.0, 1.0), aspect="auto")
        return fig

    from fahex_analysis.report import figure_replay

    seen: list[bool] = []
    original = figure_replay.replayed

    @contextlib.contextmanager
    def spy(fig: figs.Figure, recording: figure_replay.Recording) -> Iterator[None]:
        seen.append(recording.complete)
        with original(fig, recording):
            yield

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(figs, "replayed", spy)
        pdf = figs.save_figure(with_image(), tmp_path / "image", "fig", dpi=DPI)[0]
    assert seen == [False]
    with _pdf_walked_as_before():
        walked = figs.save_figure(with_image(), tmp_path / "walked", "fig", dpi=DPI)[0]
    assert pdf.read_bytes() == walked.read_bytes()


def test_one_write_of_the_page_gives_the_same_pdf_bytes(tmp_path: Path) -> None:
    from fahex_analysis.report import figure_replay

    @contextlib.contextmanager
    def each_write(pdf_file: object) -> Iterator[None]:
        yield

    with _pdf_walked_as_before():
        at_once = figs.save_figure(_figure(), tmp_path / "once", "fig", dpi=DPI)[0]
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(figure_replay, "_one_write", each_write)
            piecewise = figs.save_figure(_figure(), tmp_path / "pieces", "fig", dpi=DPI)[0]
    assert at_once.read_bytes() == piecewise.read_bytes()


@pytest.mark.parametrize("enabled", [True, False])
def test_the_collectors_state_is_restored(enabled: bool, tmp_path: Path) -> None:
    was = gc.isenabled()
    try:
        (gc.enable if enabled else gc.disable)()
        fig = _figure()
        assert gc.isenabled() is enabled
        figs.save_figure(fig, tmp_path, "fig", dpi=DPI)
        assert gc.isenabled() is enabled
    finally:
        (gc.enable if was else gc.disable)()
