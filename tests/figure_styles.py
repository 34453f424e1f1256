"""The report's figure style as before issue 14, for the figure tests that compare with it."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import pytest

from fahex_analysis.report import figures as figs


@contextlib.contextmanager
def full_faces() -> Iterator[None]:
    """The report's style without the cut font (the full DejaVu Sans faces)."""
    import matplotlib

    @contextlib.contextmanager
    def plain() -> Iterator[None]:
        with matplotlib.rc_context(dict(figs._STYLE)):
            yield

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(figs, "_style", plain)
        yield
