"""The PDF drawn from the PNG's draw: each save walks the figure's artists once, not per file.

A matplotlib save walks the whole figure for each file: every axes, axis, Tick, Line2D, Text and
legend computes its transforms, graphics context and text anchor again before it calls the
renderer, and for a report figure that walk was half of the PDF's cost. Both walks of one save
make the same renderer calls in the same order from the same layout, on another scale: the
PNG's in pixels at its dpi, the PDF's in points.

So ``recorded`` notes the calls of the PNG's draw (``draw_path``, ``draw_markers``,
``draw_text``, each with a copy of its graphics context and its transforms as they were) and
``replayed`` makes the PDF's draw send them to the PDF renderer, scaled from pixels to points
(a text's y turned back up: Agg's runs downwards). Paths, colours, line widths and dashes (in
points for both), fonts and drawing order are the same. A text is placed where the PNG
measured it (Agg's metrics at the PNG's dpi): within a point of where the PDF's own measure put
it, up to 2.2 pt for the last entry of a four-column legend, which is where the PNG has it.
A draw that made any other call (an image, a collection, a rasterized artist) is not replayed:
the PDF is drawn by its own walk, as before.

Either way the page's content goes to its zlib stream in one write (``_one_write``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from matplotlib.path import Path
    from matplotlib.transforms import Bbox, Transform

_RECORDED = ("draw_path", "draw_markers", "draw_text")
# Renderer calls a replay does not carry: a draw that makes one is not replayed.
_NOT_REPLAYED = (
    "draw_image",
    "draw_path_collection",
    "draw_quad_mesh",
    "draw_gouraud_triangles",
    "draw_tex",
    "start_rasterizing",
)


class _Context(NamedTuple):
    """A graphics context as a call found it: its properties, its clip box and clip path [px]."""

    properties: dict[str, Any]
    clip_box: Bbox | None
    clip_path: tuple[Path, Transform] | None


class _Call(NamedTuple):
    name: str  # one of _RECORDED
    context: _Context
    args: tuple[Any, ...]


def _context(gc: Any) -> _Context:
    # The clip box and path are live (TransformedBbox, TransformedPath): frozen here, in pixels,
    # as the PDF's draw runs at 72 dpi.
    box = gc.get_clip_rectangle()
    path, affine = gc.get_clip_path()
    return _Context(
        dict(vars(gc)),
        None if box is None else box.frozen(),
        None if path is None else (path, affine.frozen()),
    )


def _apply(context: _Context, gc: Any, to_points: Transform) -> None:
    """``gc`` (the PDF's) given ``context``'s properties, its clip in points."""
    from types import SimpleNamespace

    from matplotlib.transforms import TransformedPath

    gc.copy_properties(SimpleNamespace(**context.properties))
    box, clip = context.clip_box, context.clip_path
    gc.set_clip_rectangle(None if box is None else box.transformed(to_points))
    gc.set_clip_path(None if clip is None else TransformedPath(clip[0], clip[1] + to_points))


class Recording:
    """The renderer calls of one raster draw, in order, in its pixels."""

    def __init__(self) -> None:
        self.calls: list[_Call] = []
        self.complete = False  # a whole draw was recorded, with only _RECORDED calls
        self.dpi = 0.0
        self.height_px = 0.0

    @contextlib.contextmanager
    def watching(self, renderer: Any, dpi: float) -> Iterator[None]:
        """``renderer``'s calls noted while inside (each still draws as before)."""
        own = {name: vars(renderer).get(name) for name in (*_RECORDED, *_NOT_REPLAYED)}
        missed: list[str] = []
        notes: dict[str, Callable[..., None]] = {
            "draw_path": self._path,
            "draw_markers": self._markers,
            "draw_text": self._text,
        }
        for name, note in notes.items():
            setattr(renderer, name, _noting(note, getattr(renderer, name)))
        for name in _NOT_REPLAYED:
            if hasattr(renderer, name):
                setattr(renderer, name, _flagging(name, missed, getattr(renderer, name)))
        self.calls.clear()
        self.complete = False
        self.dpi, self.height_px = dpi, float(renderer.height)
        try:
            yield
            self.complete = not missed
        finally:
            for name, method in own.items():
                if method is not None:
                    setattr(renderer, name, method)  # Agg's C++ methods are instance attributes
                elif name in vars(renderer):
                    delattr(renderer, name)

    def _path(self, gc: Any, path: Any, transform: Any, rgbFace: Any = None) -> None:
        self.calls.append(_Call("draw_path", _context(gc), (path, transform.frozen(), rgbFace)))

    def _markers(
        self,
        gc: Any,
        marker_path: Any,
        marker_trans: Any,
        path: Any,
        trans: Any,
        rgbFace: Any = None,
    ) -> None:
        args = (marker_path, marker_trans.frozen(), path, trans.frozen(), rgbFace)
        self.calls.append(_Call("draw_markers", _context(gc), args))

    def _text(
        self,
        gc: Any,
        x: float,
        y: float,
        s: str,
        prop: Any,
        angle: float,
        ismath: Any = False,
        mtext: Any = None,
    ) -> None:
        args = (x, y, s, prop.copy(), angle, ismath, mtext)
        self.calls.append(_Call("draw_text", _context(gc), args))

    def replay(self, renderer: Any) -> None:
        """Make the recorded calls on ``renderer`` (the PDF's: points, y upwards)."""
        from matplotlib.transforms import Affine2D

        scale = 72.0 / self.dpi
        to_points = Affine2D().scale(scale)
        with _one_write(getattr(renderer, "file", None)):
            for name, context, args in self.calls:
                gc = renderer.new_gc()
                _apply(context, gc, to_points)
                if name == "draw_path":
                    path, transform, face = args
                    renderer.draw_path(gc, path, transform + to_points, face)
                elif name == "draw_markers":
                    marker, marker_trans, path, trans, face = args
                    renderer.draw_markers(
                        gc, marker, marker_trans + to_points, path, trans + to_points, face
                    )
                else:
                    x, y, s, prop, angle, ismath, mtext = args
                    y_up = self.height_px - y
                    renderer.draw_text(
                        gc, x * scale, y_up * scale, s, prop, angle, ismath=ismath, mtext=mtext
                    )
                gc.restore()


def _noting(note: Callable[..., None], draw: Callable[..., Any]) -> Callable[..., Any]:
    def noted(*args: Any, **kwargs: Any) -> Any:
        note(*args, **kwargs)
        return draw(*args, **kwargs)

    return noted


def _flagging(name: str, missed: list[str], draw: Callable[..., Any]) -> Callable[..., Any]:
    def flagged(*args: Any, **kwargs: Any) -> Any:
        missed.append(name)
        return draw(*args, **kwargs)

    return flagged


@contextlib.contextmanager
def _one_write(pdf_file: Any) -> Iterator[None]:
    """The page's content written to its stream at once, on the way out.

    Why: the PDF backend compresses each operator line as it comes (``Stream.write`` feeds its
    zlib object tens of bytes at a time, thousands of calls a figure, a sixth of the PDF's
    time). zlib's output does not depend on how its input is cut, so one write gives the same
    bytes.
    """
    write = getattr(pdf_file, "write", None)
    stream = getattr(pdf_file, "currentstream", None)
    if write is None or stream is None:
        yield
        return
    chunks: list[bytes] = []

    def flush() -> None:
        if chunks:
            data = b"".join(chunks)
            chunks.clear()
            write(data)

    def buffered(data: bytes) -> None:
        if pdf_file.currentstream is stream:
            chunks.append(data)
        else:  # another stream, or the file itself: after what is held, in order
            flush()
            write(data)

    pdf_file.write = buffered
    try:
        yield
    finally:
        del pdf_file.write
        flush()


@contextlib.contextmanager
def recorded(fig: Figure, dpi: float) -> Iterator[Recording]:
    """Inside: ``fig``'s draws (the PNG's, on Agg at ``dpi``) are noted as they draw."""
    from matplotlib.figure import Figure

    recording = Recording()

    def draw(renderer: Any) -> None:
        with recording.watching(renderer, dpi):
            Figure.draw(fig, renderer)

    fig.draw = draw  # type: ignore[method-assign]
    try:
        yield recording
    finally:
        del fig.draw


@contextlib.contextmanager
def replayed(fig: Figure, recording: Recording) -> Iterator[None]:
    """Inside: ``fig``'s draw makes ``recording``'s calls if it is complete, else draws as
    before; either way the page's content is written at once (``_one_write``)."""
    from matplotlib.figure import Figure

    def draw(renderer: Any) -> None:
        with _one_write(getattr(renderer, "file", None)):
            Figure.draw(fig, renderer)

    fig.draw = recording.replay if recording.complete else draw  # type: ignore[method-assign]
    try:
        yield
    finally:
        del fig.draw
