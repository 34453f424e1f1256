"""The fuzz harness of ``benchmarks/bench_fuzz.py``: its mutations, its verdicts, and a short run.

The harness tests are fast: they check that the forked-child runner tells a traceback, a hang
and a memory blow-up apart (by replacing the CLI's ``main`` before forking). The slow test runs
20 mutated logs of every available format through the same harness the benchmark uses and asserts
no traceback, hang, crash or RSS over 600 MB.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def bf() -> Iterator[ModuleType]:
    """The ``bench_fuzz`` module (benchmarks/ is not a package; put it on the path)."""
    sys.path.insert(0, str(BENCH))
    try:
        import bench_fuzz

        yield bench_fuzz
    finally:
        sys.path.remove(str(BENCH))


def test_mutations_are_seeded_and_of_their_kind(bf: ModuleType) -> None:
    data = bytes(range(200)) * 100  # 20000 bytes: k/20 cuts are whole multiples of 1000
    for kind in bf.KINDS:
        a = bf.mutate(data, kind, bf.case_rng(3, "ulog", 7))
        b = bf.mutate(data, kind, bf.case_rng(3, "ulog", 7))
        c = bf.mutate(data, kind, bf.case_rng(4, "ulog", 7))
        assert a == b, kind
        assert a[0] != c[0] or a[1] != c[1], kind
        assert a[1].startswith(kind.replace("truncate", "truncate "))
    cut, _ = bf.mutate(data, "truncate", np.random.default_rng(0))
    assert len(cut) < len(data) and data.startswith(cut) and len(cut) % (len(data) // 20) == 0
    flipped, _ = bf.mutate(data, "flip", np.random.default_rng(0))
    assert (
        len(flipped) == len(data)
        and 1 <= sum(x != y for x, y in zip(flipped, data, strict=True)) <= 16
    )
    grown, _ = bf.mutate(data, "dup", np.random.default_rng(0))
    assert len(grown) > len(data)


def test_split_cases_covers_the_total(bf: ModuleType) -> None:
    counts = bf.split_cases(1000, bf.FORMATS)
    assert sum(counts.values()) == 1000 and min(counts.values()) >= 166


def _fake_cases(bf: ModuleType, tmp_path: Path, n: int) -> list[Any]:
    log = tmp_path / "x.ulg"
    log.write_bytes(b"ULog\x01\x12\x35" + bytes(64))
    base = bf.Base("ulog", "fake", log, log, "0" * 64)
    return [bf.Case(0, "ulog", i, base, "flip") for i in range(n)]


def _boom(argv: Any) -> int:
    raise RuntimeError("bad day")


def _sleep(argv: Any) -> int:
    time.sleep(60)
    return 0


def _bomb(argv: Any) -> int:
    block = bytearray(8 * 2**30)  # past the harness's address-space cap: MemoryError at once
    return len(block)


def _clean(argv: Any) -> int:
    print("fahex-ingest: x.ulg: not a readable log", file=sys.stderr)
    return 2


@pytest.mark.parametrize(
    ("main", "status"),
    [(_boom, "traceback"), (_sleep, "hang"), (_bomb, "oom"), (_clean, "clean")],
)
def test_runner_classifies_each_failure(
    bf: ModuleType, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, main: Any, status: str
) -> None:
    from fahex_analysis.cli import ingest as ingest_cli

    monkeypatch.setattr(ingest_cli, "main", main)  # children are forked: they see the patch
    work = tmp_path / "cases"
    work.mkdir()
    cases = _fake_cases(bf, tmp_path, 1)
    (outcome,) = bf.run_cases(cases, work, timeout_s=1.0, mem_cap_mb=512, preload=False)
    assert outcome.status == status, outcome
    if status == "traceback":
        assert outcome.exc_type == "RuntimeError" and outcome.message == "bad day"
        assert outcome.frame.startswith("tests/test_fuzz_smoke.py:") and "_boom" in outcome.frame
    if status == "hang":
        assert "_sleep" in outcome.frame
    assert list(work.iterdir()) == []  # case folders are removed once classified


@pytest.mark.slow
def test_fuzz_smoke_every_format(bf: ModuleType, tmp_path: Path) -> None:
    report = bf.run_fuzz(per_format=20, seed=0, jobs=2, timeout_s=30.0, workdir=tmp_path)
    assert report.outcomes, "no format had a base log"
    assert not bf.failures(report.outcomes), bf.render(report)
    assert not report.stray_in_work
