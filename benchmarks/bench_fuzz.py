"""Seeded fuzz benchmark of ingest: mutated logs of every format, no traceback, hang or RSS blow-up.

Each case is a valid base log (see ``fuzz_bases``) with one mutation — truncation at k/20 of its
length, 1–16 random byte flips, 1–4 overwritten 4/8-byte integers with extreme values (0, 2^31-1,
2^32-1, 2^63, -1) at random offsets, or a duplicated chunk of bytes — fed to ``fahex-ingest CASE
--no-cache --allow-missing --out TMP``. ``--allow-missing`` lets foreign logs go past the table
check into cleaning, clock mapping and saving, where more can break.

Every case runs the CLI's ``main`` in its own forked child (the project is imported once, before
forking, so a case costs its ingest only): ``RLIMIT_AS`` caps the child at its start size plus
``--mem-cap-mb`` so a decompression bomb cannot take the machine down, faulthandler stops it after
``--timeout`` seconds (dumping where it was), the parent kills it shortly after if even that fails,
and ``wait4`` gives its peak RSS. Outcomes: ok (exit 0), clean (exit 2, one ``fahex-ingest:``
line), multiline (exit 2 with more lines), traceback (any other exception: type, message, innermost
project frame), hang (timeout), oom (MemoryError, or killed by SIGKILL), crash (another signal,
e.g. SIGSEGV).
Peak RSS includes the ~150 MB of the imported project that a ``fahex-ingest`` process has too.

Deterministic for a given ``--seed``: case ``i`` of a format draws its mutation from
``numpy.random.default_rng([seed, format_index, i])`` and the bases are built from fixed seeds.
Reproduce one case with ``--only FORMAT:INDEX --keep-cases DIR`` (the mutated log stays in DIR).
Run: ``python benchmarks/bench_fuzz.py [--seed 0] [--cases 1000] [--jobs 2] [--json out.json]``.
Not part of CI's time budget (~1 s of CPU per case); ``tests/test_fuzz_smoke.py`` runs a few.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import faulthandler
import json
import os
import re
import resource
import shutil
import signal
import sys
import tempfile
import time
import traceback
import warnings
from collections import Counter, deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
from fuzz_bases import FORMATS, Base, build_bases

REPO = Path(__file__).resolve().parents[1]
KINDS = ("truncate", "flip", "int", "dup")
# Extreme integers by width; 2^63 has no 4-byte form, its analogue there is the sign bit 2^31.
EXTREMES = {4: (0, 2**31 - 1, 2**31, 2**32 - 1), 8: (0, 2**31 - 1, 2**32 - 1, 2**63, 2**64 - 1)}
REGION_BYTES = 4096  # headers and summaries sit in the first/last few KiB: aim integers there
RSS_LIMIT_MB = 600.0
GRACE_S = 10.0  # parent-side kill after the child's own timeout, for a child stuck in C code
STATUSES = ("ok", "clean", "multiline", "traceback", "hang", "oom", "crash")
_KEEP = frozenset({"in", "out", "stdout", "stderr", "result.json", "timeout.txt"})


class Case(NamedTuple):
    """One fuzz case: which base and which kind of mutation; the bytes are made on demand."""

    seed: int
    format: str
    number: int  # the case's index within its format ("index" would shadow tuple.index)
    base: Base
    kind: str

    @property
    def key(self) -> str:
        """``format:number``, what ``--only`` takes."""
        return f"{self.format}:{self.number}"

    def mutated(self) -> tuple[bytes, str]:
        """The mutated bytes of the base's target file, and a line describing the mutation."""
        data = self.base.target.read_bytes()
        data, detail = mutate(data, self.kind, case_rng(self.seed, self.format, self.number))
        return data, f"{self.kind}: {detail}"


@dataclasses.dataclass
class Outcome:
    """What one case did."""

    format: str
    index: int
    base: str
    mutation: str
    status: str
    peak_rss_mb: float
    wall_s: float
    cpu_s: float
    exc_type: str = ""
    message: str = ""
    frame: str = ""  # innermost frame inside this repository
    lib_frame: str = ""  # innermost frame of all (often in a dependency)
    stray: list[str] = dataclasses.field(default_factory=list)  # written outside --out
    warnings: int = 0

    @property
    def key(self) -> str:
        """``format:index``, what ``--only`` takes."""
        return f"{self.format}:{self.index}"


# --------------------------------------------------------------------------- mutations


def case_rng(seed: int, fmt: str, index: int) -> np.random.Generator:
    """The generator of case ``index`` of ``fmt``: independent of every other case."""
    return np.random.default_rng([seed, FORMATS.index(fmt), index])


def _offset(rng: np.random.Generator, size: int, width: int) -> int:
    """An offset for a ``width``-byte write: 40 % head, 20 % tail, 40 % anywhere."""
    top = size - width
    region = rng.choice(3, p=[0.4, 0.2, 0.4])
    if region == 0:
        return int(rng.integers(0, min(REGION_BYTES, top) + 1))
    if region == 1:
        return int(rng.integers(max(0, top - REGION_BYTES), top + 1))
    return int(rng.integers(0, top + 1))


def mutate(data: bytes, kind: str, rng: np.random.Generator) -> tuple[bytes, str]:
    """``data`` with one mutation of ``kind`` drawn from ``rng``, and a line describing it."""
    size = len(data)
    if kind == "truncate":
        k = int(rng.integers(1, 20))
        n = size * k // 20
        return data[:n], f"truncate {k}/20 ({n} of {size} bytes)"
    if kind == "flip":
        m = int(rng.integers(1, 17))
        out = bytearray(data)
        offsets = sorted(int(o) for o in rng.integers(0, size, m))
        for o in offsets:
            out[o] ^= int(rng.integers(1, 256))
        return bytes(out), f"flip {m} bytes at {offsets}"
    if kind == "int":
        m = int(rng.integers(1, 5))
        out = bytearray(data)
        parts = []
        for _ in range(m):
            width = int(rng.choice([4, 8]))
            if size < width:
                continue
            value = EXTREMES[width][int(rng.integers(len(EXTREMES[width])))]
            order: Literal["big", "little"] = "big" if rng.random() < 0.25 else "little"
            at = _offset(rng, size, width)
            out[at : at + width] = value.to_bytes(width, order)
            parts.append(f"{value:#x}/{width}{order[0]}@{at}")
        return bytes(out), f"int {', '.join(parts)}"
    if kind == "dup":
        length = int(rng.integers(16, max(17, min(65536, size // 4))))
        length = min(length, size)
        src = int(rng.integers(0, size - length + 1))
        dst = src + length if rng.random() < 0.5 else int(rng.integers(0, size + 1))
        copies = int(rng.integers(1, 4))
        chunk = data[src : src + length]
        return data[:dst] + chunk * copies + data[dst:], (
            f"dup {copies}x [{src}:{src + length}] at {dst}"
        )
    raise ValueError(f"unknown mutation kind {kind!r}; known: {', '.join(KINDS)}")


def make_case(seed: int, fmt: str, index: int, bases: Sequence[Base]) -> Case:
    """Case ``index`` of ``fmt``: bases in turn, each kind for every base in turn."""
    base = bases[index % len(bases)]
    return Case(seed, fmt, index, base, KINDS[(index // len(bases)) % len(KINDS)])


def split_cases(total: int, formats: Sequence[str]) -> dict[str, int]:
    """``total`` cases shared out evenly over ``formats`` (the first ones get the remainder)."""
    n, extra = divmod(total, len(formats))
    return {fmt: n + (1 if i < extra else 0) for i, fmt in enumerate(formats)}


# --------------------------------------------------------------------------- one case (child)


def _short(path: str) -> str:
    """A frame's file relative to the repository or to site-packages."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(REPO))
    except ValueError:
        return path.split("site-packages/", 1)[-1]


def _in_project(path: str) -> bool:
    try:
        rel = Path(path).resolve().relative_to(REPO)
    except ValueError:
        return False
    return rel.parts[0] != "benchmarks"


def _frames(exc: BaseException) -> tuple[str, str]:
    """(innermost project frame, innermost frame) of ``exc`` as ``file:line:function``."""
    stack = traceback.extract_tb(exc.__traceback__)
    project = [f for f in stack if _in_project(f.filename)]

    def fmt(f: traceback.FrameSummary) -> str:
        return f"{_short(f.filename)}:{f.lineno}:{f.name}"

    return (fmt(project[-1]) if project else "", fmt(stack[-1]) if stack else "")


def _child(case_dir: Path, log: Path, timeout_s: float, mem_cap: int) -> None:
    """Run ``fahex-ingest`` on ``log`` in this (forked) process; record what happened."""
    from fahex_analysis.cli import ingest as ingest_cli

    os.setpgid(0, 0)
    resource.setrlimit(resource.RLIMIT_AS, (mem_cap, mem_cap))
    os.chdir(case_dir)
    os.environ["XDG_CACHE_HOME"] = str(case_dir / "cache")  # --no-cache must leave it unmade
    for fd, name in ((1, "stdout"), (2, "stderr")):
        handle = os.open(case_dir / name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(handle, fd)
        os.close(handle)
    # The CLI prints through sys.stdout/sys.stderr, which a caller (pytest) may have replaced.
    sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
    sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    dump = (case_dir / "timeout.txt").open("w")
    faulthandler.dump_traceback_later(timeout_s, exit=True, file=dump)
    n_warnings = 0

    def count_warning(*_: Any, **__: Any) -> None:
        nonlocal n_warnings
        n_warnings += 1

    warnings.showwarning = count_warning  # library warnings would pass for extra error lines
    record: dict[str, Any] = {}
    argv = [str(log), "--no-cache", "--allow-missing", "--out", str(case_dir / "out")]
    try:
        record["rc"] = ingest_cli.main(argv)
    except BaseException as exc:  # the point of the harness: see every escape
        frame, lib_frame = _frames(exc)
        record.update(
            rc=None,
            exc_type=type(exc).__qualname__,
            oom=isinstance(exc, MemoryError),
            message=str(exc).splitlines()[0][:300] if str(exc) else "",
            frame=frame,
            lib_frame=lib_frame,
        )
    faulthandler.cancel_dump_traceback_later()
    record["warnings"] = n_warnings
    sys.stdout.flush()
    sys.stderr.flush()
    (case_dir / "result.json").write_text(json.dumps(record))


def _timeout_frames(text: str) -> tuple[str, str]:
    """(innermost project frame, innermost frame) of the main thread in a faulthandler dump."""
    blocks = text.split("\n\n")
    main = next((b for b in blocks if "most recent call first" in b and "Current" in b), text)
    frames = re.findall(r'File "([^"]+)", line (\d+) in (\S+)', main)
    as_text = [f"{_short(f)}:{line}:{name}" for f, line, name in frames]
    project = [t for (f, _, _), t in zip(frames, as_text, strict=True) if _in_project(f)]
    return (project[0] if project else "", as_text[0] if as_text else "")


def _classify(case: Case, mutation: str, case_dir: Path, status_word: int, usage: Any,
              wall: float, killed: bool) -> Outcome:  # fmt: skip
    out = Outcome(
        case.format,
        case.number,
        case.base.name,
        mutation,
        "crash",
        usage.ru_maxrss / 1024.0,
        wall,
        usage.ru_utime + usage.ru_stime,
    )
    result_path = case_dir / "result.json"
    timeout_text = (case_dir / "timeout.txt").read_text(errors="replace")
    if killed or "Timeout (" in timeout_text:
        out.status = "hang"
        out.frame, out.lib_frame = _timeout_frames(timeout_text)
        out.message = f"no result after {wall:.1f} s (cpu {out.cpu_s:.1f} s)"
    elif result_path.is_file():
        record = json.loads(result_path.read_text())
        out.warnings = int(record.get("warnings", 0))
        stderr = (case_dir / "stderr").read_text(errors="replace")
        lines = [ln for ln in stderr.splitlines() if ln.strip()]
        if record["rc"] is None:
            out.status = "oom" if record["oom"] else "traceback"
            out.exc_type, out.message = record["exc_type"], record["message"]
            out.frame, out.lib_frame = record["frame"], record["lib_frame"]
        elif record["rc"] == 0:
            out.status = "ok"
        elif record["rc"] == 2 and len(lines) == 1 and lines[0].startswith("fahex-ingest: "):
            out.status, out.message = "clean", lines[0][:300]
        else:
            out.status = "multiline" if record["rc"] == 2 else "traceback"
            out.exc_type = f"exit {record['rc']}, {len(lines)} lines"
            out.message = " | ".join(lines[:3])[:300]
    elif os.WIFSIGNALED(status_word):
        sig = os.WTERMSIG(status_word)
        out.status = "oom" if sig == signal.SIGKILL else "crash"
        out.message = f"killed by {signal.Signals(sig).name}"
    else:
        out.message = f"exit {os.waitstatus_to_exitcode(status_word)} without a result"
    out.stray = sorted(p.name for p in case_dir.iterdir() if p.name not in _KEEP)
    return out


# --------------------------------------------------------------------------- the run (parent)


def _vm_size_bytes() -> int:
    with open("/proc/self/status") as stream:
        for line in stream:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize in /proc/self/status")


def _prepare(case: Case, case_dir: Path) -> tuple[Path, str]:
    """Lay out the case's input under ``case_dir/in``: (path given to ingest, mutation line)."""
    inputs = case_dir / "in"
    inputs.mkdir(parents=True)
    base = case.base
    data, mutation = case.mutated()
    log = inputs / base.path.name
    if base.path.is_dir():  # a ROS 2 bag folder: copy it, then damage its storage file
        shutil.copytree(base.path, log)
        (log / base.target.relative_to(base.path)).write_bytes(data)
    else:
        log.write_bytes(data)
    return log, mutation


def _preload() -> None:
    """Import everything a case may use, once, so forked children start warm.

    The list holds what ingest imports lazily too (measured: the modules a child added to
    ``sys.modules``); without it every child compiles them again (no .pyc here).
    """
    import importlib

    for name in (
        "mcap.reader",
        "pyarrow.parquet",
        "pyarrow.pandas_compat",
        "pandas.core.arrays.arrow.extension_types",
        "pymavlink.mavutil",
        "pymavlink.DFReader",
        "pymavlink.dfindexer",
        "pymavlink.dialects.v20.ardupilotmega",
        "pyulog",
        "rosbags.highlevel",
        "rosbags.rosbag1",
        "rosbags.rosbag2",
        "rosbags.usertypes",
        "rosbags.typesys.stores.ros2_humble",
        "scipy.fft",
        "fahex_analysis.cli.ingest",
        "fahex_analysis.ingest.load",
        "fahex_analysis.ingest.ros_reader",
        "fahex_analysis.ingest.mavlink_reader",
        "fahex_analysis.ingest.ulog_reader",
        "fahex_analysis.ingest.timeline",
        "fahex_analysis.ingest.clock",
    ):
        with contextlib.suppress(ImportError):  # a module another helper renamed: just slower
            importlib.import_module(name)


def run_cases(
    cases: Sequence[Case],
    work: Path,
    *,
    jobs: int = 2,
    timeout_s: float = 20.0,
    mem_cap_mb: float = 2048.0,
    keep: Path | None = None,
    keep_all: bool = False,
    preload: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> list[Outcome]:
    """Run every case in a forked child, ``jobs`` at a time; outcomes in case order.

    ``keep``: copy each case's folder there (the mutated input, stdout, stderr) when it failed
    (traceback, hang, oom, crash, stray writes), or every one with ``keep_all``. Case folders
    are otherwise deleted as soon as they are classified. ``preload`` imports every reader
    before forking, so that each child does not import them again.
    """
    if preload:
        _preload()
    mem_cap = _vm_size_bytes() + int(mem_cap_mb * 2**20)
    pending = deque(cases)
    running: dict[int, tuple[Case, str, Path, float, bool]] = {}
    done: dict[str, Outcome] = {}
    while pending or running:
        while pending and len(running) < jobs:
            case = pending.popleft()
            case_dir = work / f"{case.format}-{case.number:05d}"
            log, mutation = _prepare(case, case_dir)
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:  # child: never return into the parent's loop
                code = 0
                try:
                    _child(case_dir, log, timeout_s, mem_cap)
                except BaseException:
                    code = 70
                os._exit(code)
            with contextlib.suppress(OSError):  # both sides set it: a kill always hits the group
                os.setpgid(pid, pid)
            running[pid] = (case, mutation, case_dir, time.monotonic(), False)
        time.sleep(0.02)
        for pid, (case, mutation, case_dir, started, killed) in list(running.items()):
            wpid, status_word, usage = os.wait4(pid, os.WNOHANG)
            wall = time.monotonic() - started
            if wpid == 0:
                if not killed and wall > timeout_s + GRACE_S:
                    try:
                        os.killpg(pid, signal.SIGKILL)
                    except OSError:
                        os.kill(pid, signal.SIGKILL)
                    running[pid] = (case, mutation, case_dir, started, True)
                continue
            del running[pid]
            outcome = _classify(case, mutation, case_dir, status_word, usage, wall, killed)
            done[case.key] = outcome
            failed = outcome.status not in ("ok", "clean", "multiline") or outcome.stray
            if keep is not None and (failed or keep_all):
                shutil.copytree(case_dir, keep / case_dir.name, dirs_exist_ok=True)
            shutil.rmtree(case_dir, ignore_errors=True)
            if progress is not None:
                progress(len(done), len(cases))
    return [done[c.key] for c in cases]


class FuzzReport(NamedTuple):
    """Everything one fuzz run found."""

    seed: int
    bases: dict[str, list[Base]]
    outcomes: list[Outcome]
    stray_in_work: list[str]  # anything a case wrote beside its own folder
    seconds: float


def run_fuzz(
    formats: Sequence[str] = FORMATS,
    *,
    seed: int = 0,
    cases: int | None = None,
    per_format: int | None = None,
    only: Sequence[str] = (),
    timeout_s: float = 20.0,
    jobs: int = 2,
    mem_cap_mb: float = 2048.0,
    reallogs: Path | None = None,
    keep: Path | None = None,
    workdir: Path | None = None,
    say: Callable[[str], None] = print,
    progress: Callable[[int, int], None] | None = None,
) -> FuzzReport:
    """Build the bases, make the cases (``cases`` in all or ``per_format`` each) and run them."""
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="fahex-fuzz-", dir=workdir) as tmp:
        root = Path(tmp)
        bases = build_bases(root / "bases", formats, reallogs=reallogs, say=say)
        available = [f for f in formats if bases[f]]
        if per_format is not None:
            counts = {f: per_format for f in available}
        else:
            counts = split_cases(1000 if cases is None else cases, available) if available else {}
        wanted = {tuple(k.split(":")) for k in only}
        todo = [
            make_case(seed, fmt, i, bases[fmt])
            for fmt in available
            for i in range(counts[fmt] if not wanted else max(int(i) for _, i in wanted) + 1)
            if not wanted or (fmt, str(i)) in wanted
        ]
        work = root / "cases"
        work.mkdir()
        if keep is not None:
            keep.mkdir(parents=True, exist_ok=True)
        outcomes = run_cases(
            todo,
            work,
            jobs=jobs,
            timeout_s=timeout_s,
            mem_cap_mb=mem_cap_mb,
            keep=keep,
            keep_all=bool(only),
            progress=progress,
        )
        stray = sorted(p.name for p in root.iterdir() if p.name not in ("bases", "cases"))
        stray += sorted(p.name for p in work.iterdir())
    return FuzzReport(seed, bases, outcomes, stray, time.monotonic() - t0)


# --------------------------------------------------------------------------- reporting


def format_table(outcomes: Sequence[Outcome]) -> dict[str, dict[str, float]]:
    """Per format (and "all"): case count, count per status, RSS > limit, max RSS, median wall."""
    table: dict[str, dict[str, float]] = {}
    groups: dict[str, list[Outcome]] = {}
    for o in outcomes:
        groups.setdefault(o.format, []).append(o)
    groups["all"] = list(outcomes)
    for fmt, group in groups.items():
        row: dict[str, float] = {"cases": len(group)}
        counts = Counter(o.status for o in group)
        row.update({s: counts.get(s, 0) for s in STATUSES})
        row["rss>600"] = sum(o.peak_rss_mb > RSS_LIMIT_MB for o in group)
        row["stray"] = sum(bool(o.stray) for o in group)
        row["max_rss_mb"] = max((o.peak_rss_mb for o in group), default=0.0)
        row["median_s"] = float(np.median([o.wall_s for o in group])) if group else 0.0
        row["max_s"] = max((o.wall_s for o in group), default=0.0)
        table[fmt] = row
    return table


def signature(o: Outcome) -> str:
    """What groups failures: status, exception type and innermost project frame (no line)."""
    frame = o.frame.rsplit(":", 2)
    where = f"{frame[0]}:{frame[2]}" if len(frame) == 3 else (o.frame or o.lib_frame)
    return f"{o.status} {o.exc_type} @ {where}".replace("  ", " ")


def failures(outcomes: Sequence[Outcome]) -> dict[str, list[Outcome]]:
    """Failing outcomes (traceback, hang, oom, crash, RSS over the limit, stray writes), grouped."""
    groups: dict[str, list[Outcome]] = {}
    for o in outcomes:
        if o.status in ("traceback", "hang", "oom", "crash"):
            groups.setdefault(signature(o), []).append(o)
        elif o.peak_rss_mb > RSS_LIMIT_MB:
            groups.setdefault(f"rss>{RSS_LIMIT_MB:.0f}MB ({o.status})", []).append(o)
        if o.stray:
            groups.setdefault(f"stray writes {o.stray}", []).append(o)
    return dict(sorted(groups.items(), key=lambda kv: -len(kv[1])))


def notes(outcomes: Sequence[Outcome]) -> dict[str, list[Outcome]]:
    """Errors that are not failures but not right either: several lines, a MemoryError named."""
    groups: dict[str, list[Outcome]] = {}
    for o in outcomes:
        if o.status == "multiline":
            groups.setdefault(f"multiline error ({o.format})", []).append(o)
        elif o.status == "clean" and "MemoryError" in o.message:
            groups.setdefault(f"clean error naming MemoryError ({o.format})", []).append(o)
    return groups


def wrapped_exceptions(outcomes: Sequence[Outcome]) -> Counter[str]:
    """Exception class names quoted inside clean errors ("(ValueError: …)"): what readers raised."""
    names: Counter[str] = Counter()
    for o in outcomes:
        if o.status in ("clean", "multiline"):
            names.update(set(re.findall(r"\((Exception|[A-Z]\w*(?:Error|Exception))\b", o.message)))
    return names


def _clean_shape(message: str) -> str:
    """A clean error with paths and numbers blanked, to count kinds of message."""
    text = re.sub(r"^fahex-ingest: \S+: ", "", message)
    text = re.sub(r"/\S+", "PATH", text)
    return re.sub(r"\d+", "N", text)[:90]


def render(report: FuzzReport) -> str:
    """The text report: bases, the per-format table, every failure signature with a reproducer."""
    lines = [f"seed {report.seed}, {len(report.outcomes)} cases in {report.seconds:.0f} s"]
    for fmt, bases in report.bases.items():
        names = ", ".join(b.name for b in bases) or "none (skipped)"
        lines.append(f"  {fmt:<9} bases: {names}")
    cols = ("cases", *STATUSES, "rss>600", "stray", "max_rss_mb", "median_s", "max_s")
    heads = ("cases", "ok", "clean", "multi", "trace", "hang", "oom", "crash", "rss>600",
             "stray", "maxRSS", "med s", "max s")  # fmt: skip
    lines.append("")
    lines.append(f"{'format':<10}" + "".join(f"{h:>8}" for h in heads))
    for fmt, row in format_table(report.outcomes).items():
        cells = [
            f"{row[c]:8.1f}" if c.endswith(("_mb", "_s")) else f"{int(row[c]):8d}" for c in cols
        ]
        lines.append(f"{fmt:<10}" + "".join(cells))
    groups = failures(report.outcomes)
    lines.append("")
    lines.append(f"{len(groups)} distinct failure signatures")
    for sig, group in groups.items():
        first = group[0]
        formats = Counter(o.format for o in group)
        lines.append(
            f"- {sig}  ×{len(group)} ({', '.join(f'{f} {n}' for f, n in formats.items())})"
        )
        if first.message:
            lines.append(f"    {first.message[:160]}")
        if first.frame or first.lib_frame:
            lines.append(f"    at {first.frame or '-'} (innermost: {first.lib_frame or '-'})")
        lines.append(
            f"    e.g. --seed {report.seed} --only {first.key}: "
            f"base {first.base}, {first.mutation[:120]}"
        )
    wrapped = wrapped_exceptions(report.outcomes)
    if wrapped:
        listing = ", ".join(f"{name} {n}" for name, n in wrapped.most_common())
        lines.append(f"exceptions quoted in clean errors: {listing}")
    for note, group in notes(report.outcomes).items():
        first = group[0]
        lines.append(f"note: {note} ×{len(group)}: {first.message[:150]}")
        lines.append(f"    e.g. --seed {report.seed} --only {first.key}: {first.mutation[:100]}")
    if report.stray_in_work:
        lines.append(f"written beside the case folders: {report.stray_in_work}")
    return "\n".join(lines)


def to_json(report: FuzzReport) -> dict[str, Any]:
    """The JSON summary: config, bases, table, failure groups, clean-message kinds, non-ok cases."""
    clean: dict[str, Counter[str]] = {}
    for o in report.outcomes:
        if o.status in ("clean", "multiline"):
            clean.setdefault(o.format, Counter())[_clean_shape(o.message)] += 1
    return {
        "seed": report.seed,
        "seconds": report.seconds,
        "bases": {
            f: [{"name": b.name, "file": b.target.name, "sha256": b.sha256} for b in bases]
            for f, bases in report.bases.items()
        },
        "table": format_table(report.outcomes),
        "failures": {
            sig: {"count": len(g), "cases": [dataclasses.asdict(o) for o in g[:5]]}
            for sig, g in failures(report.outcomes).items()
        },
        "notes": {
            note: {"count": len(g), "cases": [dataclasses.asdict(o) for o in g[:5]]}
            for note, g in notes(report.outcomes).items()
        },
        "clean_messages": {f: dict(c.most_common(15)) for f, c in clean.items()},
        "wrapped_exceptions": dict(wrapped_exceptions(report.outcomes).most_common()),
        "not_ok": [dataclasses.asdict(o) for o in report.outcomes if o.status != "ok"],
        "stray_in_work": report.stray_in_work,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Command line; exit 1 when any case failed (traceback, hang, oom, crash, RSS, stray)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cases", type=int, default=1000, help="cases in all (default 1000)")
    parser.add_argument("--per-format", type=int, help="cases per format instead of --cases")
    parser.add_argument("--formats", default=",".join(FORMATS), help="comma list (default all)")
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds per case")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--mem-cap-mb", type=float, default=2048.0,
                        help="RLIMIT_AS headroom over the child's start size")  # fmt: skip
    parser.add_argument("--only", default="", help="comma list of FORMAT:INDEX cases")
    parser.add_argument("--keep-cases", type=Path, help="copy failing case folders here")
    parser.add_argument(
        "--reallogs", type=Path, help="real-log folder (default ../shared/reallogs)"
    )
    parser.add_argument("--workdir", type=Path, help="scratch parent folder (default $TMPDIR)")
    parser.add_argument("--json", type=Path, help="write the JSON summary here")
    args = parser.parse_args(argv)
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    unknown = sorted(set(formats) - set(FORMATS))
    if unknown or args.jobs < 1:
        parser.error(f"unknown formats {unknown}; known: {', '.join(FORMATS)}; --jobs ≥ 1")

    def progress(n: int, total: int) -> None:
        if n % 50 == 0 or n == total:
            print(f"bench_fuzz: {n}/{total} cases", file=sys.stderr, flush=True)

    report = run_fuzz(
        formats,
        seed=args.seed,
        cases=args.cases,
        per_format=args.per_format,
        only=[k for k in args.only.split(",") if k],
        timeout_s=args.timeout,
        jobs=args.jobs,
        mem_cap_mb=args.mem_cap_mb,
        reallogs=args.reallogs,
        keep=args.keep_cases,
        workdir=args.workdir,
        say=lambda s: print(s, file=sys.stderr),
        progress=progress,
    )
    print(render(report))
    if args.json is not None:
        args.json.write_text(json.dumps(to_json(report), indent=1))
    return 1 if failures(report.outcomes) or report.stray_in_work else 0


if __name__ == "__main__":
    sys.exit(main())
