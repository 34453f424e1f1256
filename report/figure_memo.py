"""What ``save_figure`` asks matplotlib once per state instead of on every query (issue 14).

matplotlib recomputes a text's layout and an axis's ticks and tick label boxes on every query,
and the layout engine and each file's draw query them many times over: each axes' tight box
asks both axis, four spines and the label alignment, each of which updates the axis's ticks
again (locator, formatter, one Tick per value) and lays out and boxes every tick label again
(font lookup, font tables, line metrics). Their results depend only on the state in the keys
below, so inside ``measured_once`` one computation serves every query until that state changes
(figure 1: 96 tick updates and 128 label boxings for 560 and 288 queries, 282 text layouts for
862).

It also makes fewer Tick artists: matplotlib places, and so first makes, a Tick for every value
the locator returns, two beyond the view on each side with the default locator, and draws those
in view (figure 1: 240 Ticks made, 96 drawn, each ~0.4 ms of Line2D and Text set-up). Here the
labels are formatted from all the values as matplotlib does (the format and offset follow from
all of them) and Ticks are placed for those in view only: the ticks drawn are the same.

The methods are shadowed per artist (instance attributes over the private matplotlib 3.11
methods named below; ``tests/test_report_figures.py`` checks they exist), not on the classes,
so nothing outside the figure and the ``with`` block sees it.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.axis import Axis, Tick
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.text import Text
    from matplotlib.transforms import Bbox

TEXT_LAYOUT = "_get_layout"  # Text._get_layout(renderer)
AXIS_TICKS = "_update_ticks"  # Axis._update_ticks(): the ticks to draw, placed and labelled
AXIS_LABEL_BOXES = "_get_ticklabel_bboxes"  # Axis._get_ticklabel_bboxes(ticks, renderer)
AXIS_METHODS = (AXIS_TICKS, AXIS_LABEL_BOXES)


def _axis_state(axis: Axis) -> tuple[Any, ...]:
    """What an axis's ticks and boxes follow from.

    The view, the axes' place in pixels (the locator's tick space; the labels' positions), the
    figure's dpi, the locators and formatters (swapped by ``figures._ticks_fixed``) and the tick
    lists (replaced if the axis is cleared).
    """
    return (
        tuple(axis.get_view_interval()),
        axis.axes.bbox.bounds,
        axis.get_figure(root=True).dpi,  # type: ignore[union-attr]
        id(axis.major.locator),
        id(axis.major.formatter),
        id(axis.minor.locator),
        id(axis.minor.formatter),
        id(axis.majorTicks),
        id(axis.minorTicks),
    )


def _ticks_key(axis: Axis) -> tuple[Any, ...]:
    """What the ticks to draw follow from: ``_axis_state``, but not the axes' size or the dpi
    once the locators and formatters are fixed lists (``figures._ticks_fixed``, after the
    layout), so the PDF's draw takes the ticks the PNG's was given, placed as they are."""
    from matplotlib.ticker import FixedFormatter, FixedLocator, NullFormatter, NullLocator

    state = _axis_state(axis)
    fixed = all(
        isinstance(ticker.locator, FixedLocator | NullLocator)
        and isinstance(ticker.formatter, FixedFormatter | NullFormatter)
        and getattr(ticker.locator, "nbins", None) is None  # its values are all of its list
        for ticker in (axis.major, axis.minor)
    )
    return (state[0], *state[3:]) if fixed else state


def _text_key(text: Text, renderer: Any) -> tuple[Any, ...]:
    return (
        id(renderer),
        text.get_figure(root=True).dpi,  # type: ignore[union-attr]
        text.get_text(),
        hash(text.get_fontproperties()),
        text.get_usetex(),
        text.get_parse_math(),
        text.get_linespacing(),
        text._get_multialignment(),  # type: ignore[attr-defined]
        text.get_horizontalalignment(),
        text.get_verticalalignment(),
        text.get_rotation(),
        text.get_rotation_mode(),
    )


def _in_view(axis: Axis, locs: Any) -> list[bool]:
    """Which of ``locs`` ``Axis._update_ticks`` would draw (its own test, value by value)."""
    from matplotlib import transforms

    low, high = sorted(axis.get_view_interval())
    transform = axis.get_transform()
    interval = transform.transform([low, high])
    keep = []
    for loc in locs:
        try:
            loc_t = transform.transform(loc)
        except AssertionError:  # a masked value some scales make: matplotlib skips it too
            keep.append(False)
        else:
            close = transforms._interval_contains_close  # type: ignore[attr-defined]
            keep.append(bool(close(interval, loc_t)))
    return keep


def _ticks_in_view(axis: Axis) -> list[Tick]:
    """``Axis._update_ticks()``, placing Ticks for the values in view only (module docstring)."""
    from matplotlib.ticker import NullLocator

    drawn: list[Tick] = []
    groups = (
        (axis._major_tick_kw, axis.major, axis.get_majorticklocs, axis.get_major_ticks),  # type: ignore[attr-defined]
        (axis._minor_tick_kw, axis.minor, axis.get_minorticklocs, axis.get_minor_ticks),  # type: ignore[attr-defined]
    )
    for tick_kw, ticker, locs_of, ticks_of in groups:
        visible = axis._tick_group_visible(tick_kw)  # type: ignore[attr-defined]
        if not visible or isinstance(ticker.locator, NullLocator):
            continue
        assert ticker.formatter is not None
        locs = locs_of()  # as matplotlib asks: minor values on a major one are left out
        # Every value is formatted (the format and offset follow from all), as matplotlib does.
        labels = ticker.formatter.format_ticks(locs)  # type: ignore[arg-type]
        in_view = _in_view(axis, locs)
        shown = [(loc, text) for loc, text, k in zip(locs, labels, in_view, strict=True) if k]
        for tick, (loc, label) in zip(ticks_of(len(shown)), shown, strict=True):
            tick.update_position(loc)
            tick.label1.set_text(label)
            tick.label2.set_text(label)
            drawn.append(tick)
    return drawn


def _text_layout(
    text: Text, layouts: dict[tuple[Any, ...], tuple[Any, object]]
) -> Callable[..., Any]:
    from matplotlib.text import Text

    original = getattr(Text, TEXT_LAYOUT).__get__(text)

    def layout(renderer: Any) -> Any:
        if text.get_wrap():  # wrapping depends on the position: measure each time
            return original(renderer)
        key = _text_key(text, renderer)
        hit = layouts.get(key)
        if hit is None:
            # The renderer is kept with its entry so its id cannot be reused meanwhile.
            hit = layouts[key] = (original(renderer), renderer)
        return hit[0]

    return layout


class _AxisMemo:
    """One axis's ticks and tick label boxes, each computed once per state.

    Each keeps its last result only: a query in another state (another renderer, the PDF's
    dpi) computes afresh, so a result never outlives the state it was computed in.
    """

    def __init__(self, axis: Axis) -> None:
        self.axis = axis
        self.ticks: tuple[Any, list[Tick]] = (None, [])
        self.label_boxes: tuple[Any, tuple[list[Bbox], list[Bbox]], object] = (None, ([], []), None)

    def update_ticks(self) -> list[Tick]:
        axis = self.axis
        if axis.axes.name == "3d":  # its automatic margin narrows the view: matplotlib's own
            from matplotlib.axis import Axis

            return list(getattr(Axis, AXIS_TICKS)(axis))
        key = _ticks_key(axis)
        if self.ticks[0] != key:
            self.ticks = (key, _ticks_in_view(axis))
        return list(self.ticks[1])

    def ticklabel_boxes(self, ticks: list[Tick], renderer: Any) -> tuple[list[Bbox], list[Bbox]]:
        from matplotlib.axis import Axis

        key = (id(renderer), _axis_state(self.axis), tuple(map(id, ticks)))
        if self.label_boxes[0] != key:
            boxes = getattr(Axis, AXIS_LABEL_BOXES)(self.axis, ticks, renderer)
            self.label_boxes = (key, boxes, renderer)  # renderer kept: its id stays unique
        first, second = self.label_boxes[1]
        return list(first), list(second)


def _texts(artist: Any) -> Iterator[Text]:
    """The Text artists under ``artist``, as ``findobj`` finds them, without making Ticks.

    ``Axis.get_children`` makes a Tick for every locator value (see ``_ticks_in_view``); the
    axis's own texts and the Ticks it has are walked instead.
    """
    from matplotlib.axis import Axis
    from matplotlib.text import Text

    if isinstance(artist, Text):
        yield artist
    if isinstance(artist, Axis):
        children = [artist.label, artist.offsetText, *artist.majorTicks, *artist.minorTicks]
    else:
        children = artist.get_children()
    for child in children:
        yield from _texts(child)


@contextlib.contextmanager
def measured_once(fig: Figure) -> Iterator[Callable[[], None]]:
    """While inside, ``fig``'s texts are laid out and its axes ticked and boxed once per state.

    Yields a function covering the Text artists made since (the layout adds Ticks as the axes
    change size). Everything shadowed is removed on the way out.
    """
    layouts: dict[tuple[Any, ...], tuple[Any, object]] = {}
    texts: list[Text] = []
    axes: list[Axis] = []

    def cover() -> None:
        for text in _texts(fig):
            if TEXT_LAYOUT not in vars(text):
                setattr(text, TEXT_LAYOUT, _text_layout(text, layouts))
                texts.append(text)

    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            memo = _AxisMemo(axis)
            setattr(axis, AXIS_TICKS, memo.update_ticks)
            setattr(axis, AXIS_LABEL_BOXES, memo.ticklabel_boxes)
            axes.append(axis)
    cover()
    try:
        yield cover
    finally:
        for text in texts:
            delattr(text, TEXT_LAYOUT)
        for shadowed in axes:
            for name in AXIS_METHODS:
                delattr(shadowed, name)


def _laid_out_once(renderer: Any) -> Callable[..., None]:
    """``renderer.draw_text`` (Agg's), laying each string out once per font, size and dpi."""
    from matplotlib.backends.backend_agg import RendererAgg, get_hinting_flag

    layouts: dict[tuple[Any, ...], tuple[float, list[Any]]] = {}

    def draw_text(
        gc: Any,
        x: float,
        y: float,
        s: str,
        prop: Any,
        angle: float,
        ismath: Any = False,
        mtext: Any = None,
    ) -> None:
        if ismath:
            RendererAgg.draw_text(renderer, gc, x, y, s, prop, angle, ismath, mtext)  # type: ignore[no-untyped-call]
            return
        features = mtext.get_fontfeatures() if mtext is not None else None
        language = mtext.get_language() if mtext is not None else None
        flags = get_hinting_flag()  # type: ignore[no-untyped-call]
        key = (s, hash(prop), renderer.dpi, flags, features, language)
        hit = layouts.get(key)
        if hit is None:
            font = renderer._prepare_font(prop)
            items = list(font._layout(s, flags=flags, features=features, language=language))
            hit = layouts[key] = (prop.get_size_in_points(), items)
        # As RendererAgg.draw_text: each glyph rendered (and sized) where this text is drawn.
        size, items = hit
        glyphs = ((i.ft_object, size, i.glyph_index, 0, 1, i.x, i.y) for i in items)
        renderer._draw_text_glyphs_and_boxes(gc, x, y, angle, glyphs, [])

    return draw_text


@functools.cache
def report_canvas_class() -> type[FigureCanvasAgg]:
    """The figures' Agg canvas: its renderer lays out each text string once (per font, size).

    Agg lays a string out (font lookup, then shaping: 60-500 µs) on every ``draw_text``, and a
    figure draws the same tick label strings many times (figure 1: 167 texts, 38 different).
    The glyphs and their places depend only on the key in ``_laid_out_once``, and each is still
    rendered where it is drawn, so the pixels are the same. Made on first use, so importing
    this module loads no backend.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg

    class ReportCanvasAgg(FigureCanvasAgg):
        def get_renderer(self) -> RendererAgg:
            renderer = super().get_renderer()  # type: ignore[no-untyped-call]
            if "draw_text" not in vars(renderer):  # a renderer made just now
                renderer.draw_text = _laid_out_once(renderer)
            return renderer

    return ReportCanvasAgg
