"""Where the per-log work runs: in this process, a process pool, or a Dask cluster.

``per_log(fn, items, executor)`` is the one helper every command uses for its per-log work
(ingest, replay, metrics): it maps ``fn`` over ``items`` on any
``concurrent.futures.Executor`` and yields the results in the order of ``items``; with no
executor it runs them here, one after the other. ``open_executor(jobs, scheduler)`` gives the
executor the options ask for: none (``--jobs 1``), a ``ProcessPoolExecutor`` (``--jobs N``), or
the executor of a Dask distributed client (``--scheduler ADDRESS``; the optional ``dask`` extra,
imported only then). ``fn`` and the items must pickle (module-level functions, NamedTuples);
on a cluster of several machines, the logs, the cache and any output folder must be on paths
every worker sees.
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor
from typing import Any, TypeVar

from fahex_analysis.errors import ConfigError

T = TypeVar("T")
R = TypeVar("R")

DASK_EXTRA = "pip install 'fahex-analysis[dask]' (or: pip install 'dask[distributed]')"


def per_log(fn: Callable[[T], R], items: Iterable[T], executor: Executor | None) -> Iterator[R]:
    """``fn`` over ``items`` on ``executor`` (None: here), results in the order of ``items``.

    Results are yielded as they come in order, so the caller can keep only what it needs of
    each (the report spools figure data to disk) and its memory does not grow with the logs.
    """
    if executor is None:
        return (fn(item) for item in items)
    return executor.map(fn, items)


class DaskMissingError(ConfigError):
    """``--scheduler`` without the optional dask extra installed."""

    def __init__(self, address: str) -> None:
        super().__init__(f"--scheduler {address}: dask.distributed is not installed; {DASK_EXTRA}")


@contextlib.contextmanager
def open_executor(jobs: int = 1, scheduler: str | None = None) -> Iterator[Executor | None]:
    """The executor for ``--jobs`` / ``--scheduler``, closed (workers stopped) on exit.

    ``scheduler``: a Dask scheduler address (``tcp://host:8786``); the work runs on its
    workers through ``Client.get_executor()``. Otherwise ``jobs`` > 1 worker processes here, or
    None (run in this process). A scheduler that cannot be reached is a one-line ConfigError.
    """
    if scheduler is not None:
        try:  # the optional extra, imported only here (untyped: held as Any)
            distributed: Any = importlib.import_module("dask.distributed")
        except ImportError as exc:
            raise DaskMissingError(scheduler) from exc
        try:
            client = distributed.Client(scheduler, timeout=30, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(
                f"--scheduler {scheduler}: cannot connect to the Dask scheduler ({exc}); "
                "check the address and that the scheduler is running"
            ) from exc
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor  # multiprocessing: ~20 ms

        with ProcessPoolExecutor(max_workers=jobs) as pool:
            yield pool
        return
    yield None


__all__ = ["DaskMissingError", "open_executor", "per_log"]
