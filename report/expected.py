"""The reproducibility check: record expected metrics, compare a new run against them.

``write_expected`` stores every number with the tool version and the content hashes of the logs
it came from. ``check_expected`` compares a metrics frame with such a file and lists every number
outside tolerance (missing and extra rows count too). Checking metrics of *different* logs is
refused with ``CheckError`` rather than reported as a (false) diff.

Tolerance: a number drifts when ``|got − expected| > atol + rtol · |expected|`` (the
``numpy.isclose`` rule). Defaults ``rtol = 1e-6``, ``atol = 1e-9``: the metrics are bit-identical
run after run on one machine, so the tolerance only has to absorb libm/BLAS differences between
machines (~1e-12 relative) while catching any change of the code that moves a number visibly;
``atol`` covers numbers that are exactly zero (1e-9 m or deg is far below sensor resolution).
Counts (``n_runs``, ``n_samples``) must match exactly: a changed window is a real change.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

from fahex_analysis.errors import CheckError, ConfigError
from fahex_analysis.report.definitions import KEY_COLUMNS

if TYPE_CHECKING:
    import pandas as pd

EXPECTED_SCHEMA = "fahex-expected-metrics/1"
DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-9

DriftKind = Literal["value", "missing", "extra", "n_runs", "n_samples"]
Key = tuple[str, str, str, str, str]


class Drift(NamedTuple):
    """One number outside tolerance (or a row present on one side only)."""

    experiment: str
    controller: str
    condition: str
    metric: str
    statistic: str
    kind: DriftKind  # value | missing (expected, not computed) | extra | n_runs | n_samples
    expected: float | None
    got: float | None

    @property
    def relative_change(self) -> float | None:
        """(got − expected) / |expected|; ±inf from zero; None when a side is missing or NaN."""
        if self.expected is None or self.got is None:
            return None
        if math.isnan(self.expected) or math.isnan(self.got):
            return None
        diff = self.got - self.expected
        if self.expected == 0.0:
            return 0.0 if diff == 0.0 else math.copysign(math.inf, diff)
        return diff / abs(self.expected)


@dataclass(frozen=True)
class CheckResult:
    """Outcome of ``check_expected``: how many numbers were compared, and the drifts."""

    n_compared: int
    drifts: tuple[Drift, ...]
    rtol: float
    atol: float
    expected_tool_version: str
    path: Path

    @property
    def ok(self) -> bool:
        """True when no number drifted and no row is missing or extra."""
        return not self.drifts

    def summary(self) -> str:
        """One line: ``412 numbers compared, all within tolerance (…)`` or the drift count."""
        tol = f"rtol={self.rtol:g}, atol={self.atol:g}"
        if self.ok:
            return (
                f"{self.n_compared} numbers compared with {self.path}, all within tolerance ({tol})"
            )
        return (
            f"{len(self.drifts)} of {self.n_compared} numbers differ from {self.path} "
            f"beyond tolerance ({tol})"
        )


def _metrics_records(metrics_df: pd.DataFrame) -> list[dict[str, Any]]:
    # outputs (matplotlib, pandas) loads only when numbers are compared or written, so a
    # malformed --check file is refused before those imports.
    from fahex_analysis.report.outputs import metrics_records

    return metrics_records(metrics_df)


def logs_digest(log_hashes: Mapping[str, str]) -> str:
    """One sha256 over the sorted content hashes (names ignored: a moved log is the same log)."""
    h = hashlib.sha256()
    for value in sorted(log_hashes.values()):
        h.update(value.lower().encode("ascii", "replace") + b"\n")
    return h.hexdigest()


def _key(rec: Mapping[str, Any]) -> Key:
    return (
        rec["experiment"],
        rec["controller"],
        rec["condition"],
        rec["metric"],
        rec["statistic"],
    )


def expected_document(
    metrics_df: pd.DataFrame, *, tool_version: str, log_hashes: Mapping[str, str]
) -> dict[str, Any]:
    """The expected-metrics JSON content (numbers, tool version, log hashes and their digest)."""
    return {
        "schema": EXPECTED_SCHEMA,
        "tool_version": tool_version,
        "logs": {
            "count": len(log_hashes),
            "digest": logs_digest(log_hashes),
            "sha256": {str(k): str(v).lower() for k, v in sorted(log_hashes.items())},
        },
        "metrics": _metrics_records(metrics_df),
    }


def write_expected(
    metrics_df: pd.DataFrame,
    path: Path | str,
    *,
    tool_version: str,
    log_hashes: Mapping[str, str],
) -> Path:
    """Record the current numbers in ``path`` (JSON, written atomically); return the path."""
    target = Path(path)
    if not log_hashes:
        raise ConfigError("write_expected needs the content hashes of the logs (none given)")
    from fahex_analysis.report.outputs import dump_json

    text = dump_json(
        expected_document(metrics_df, tool_version=tool_version, log_hashes=log_hashes)
    )
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; an expected file is shared, not secret
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


class _DuplicateKey(ValueError):
    pass


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    # json keeps the last of duplicate keys silently; in a file that decides a CI verdict a
    # duplicate is an editing mistake, so refuse it.
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_count(value: object) -> bool:
    return value is None or (isinstance(value, int) and not isinstance(value, bool) and value >= 0)


def _metric_problem(i: int, m: object) -> str | None:
    """What is wrong with ``metrics[i]`` (None when it is well-formed)."""
    if not isinstance(m, dict):
        return f"metrics[{i}] must be an object, got {type(m).__name__}"
    for key in KEY_COLUMNS:
        if not isinstance(m.get(key), str):
            return f"metrics[{i}].{key} must be a string, got {m.get(key)!r}"
    if "value" not in m:
        return f"metrics[{i}] has no 'value'"
    if m["value"] is not None and not _is_number(m["value"]):
        return f"metrics[{i}].value must be a number or null, got {m['value']!r}"
    if "unit" in m and not isinstance(m["unit"], str):
        return f"metrics[{i}].unit must be a string, got {m['unit']!r}"
    for count in ("n_runs", "n_samples"):
        if count in m and not _is_count(m[count]):
            return f"metrics[{i}].{count} must be a non-negative integer or null, got {m[count]!r}"
    return None


def _document_problem(doc: dict[str, Any]) -> str | None:
    """The first thing wrong with an expected-metrics document of the right schema, or None."""
    if not isinstance(doc.get("tool_version"), str):
        return f"'tool_version' must be a string, got {doc.get('tool_version')!r}"
    logs = doc.get("logs")
    if not isinstance(logs, dict) or not isinstance(logs.get("sha256"), dict):
        return "no log hashes ('logs.sha256')"
    for name, digest in logs["sha256"].items():
        if not isinstance(digest, str) or len(digest) != 64 or not _is_hex(digest):
            return f"logs.sha256[{name!r}] must be a 64-digit hex sha256, got {digest!r}"
    metrics = doc.get("metrics")
    if not isinstance(metrics, list):
        return f"'metrics' must be a list, got {type(metrics).__name__}"
    seen: set[Key] = set()
    for i, m in enumerate(metrics):
        problem = _metric_problem(i, m)
        if problem is not None:
            return problem
        key = _key(m)
        if key in seen:
            return f"metrics[{i}] repeats {'/'.join(key)}"
        seen.add(key)
    return None


def _is_hex(text: str) -> bool:
    try:
        int(text, 16)
    except ValueError:
        return False
    return True


def read_expected(path: Path | str) -> dict[str, Any]:
    """Load and validate an expected-metrics file completely; CheckError naming the file otherwise.

    Refused: not JSON, not UTF-8, a duplicate key anywhere, another schema, a value of the wrong
    type (``metrics[3].value must be a number or null``), a row given twice. A file written by
    another tool version is accepted (see ``version_note``).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CheckError(f"{p}: expected-metrics file not found") from None
    except IsADirectoryError:
        raise CheckError(f"{p}: is a folder, not an expected-metrics file") from None
    except UnicodeDecodeError as exc:
        raise CheckError(f"{p}: not an expected-metrics JSON file (not UTF-8: {exc})") from exc
    except OSError as exc:
        raise CheckError(f"{p}: cannot read expected metrics ({exc.strerror})") from exc
    try:
        doc = json.loads(text, object_pairs_hook=_no_duplicate_keys)
    except _DuplicateKey as exc:
        raise CheckError(
            f"{p}: duplicate key {exc.args[0]!r} in an object; remove one of them"
        ) from None
    except (json.JSONDecodeError, RecursionError) as exc:
        raise CheckError(f"{p}: not an expected-metrics JSON file ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("schema") != EXPECTED_SCHEMA:
        found = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise CheckError(
            f"{p}: not an expected-metrics file (schema {found!r}, expected {EXPECTED_SCHEMA!r}); "
            "write one with --write-expected"
        )
    problem = _document_problem(doc)
    if problem is not None:
        raise CheckError(f"{p}: malformed expected-metrics file: {problem}")
    return dict(doc)


def version_note(doc: Mapping[str, Any], tool_version: str) -> str | None:
    """A one-line note when ``doc`` was recorded by another tool version, else None.

    Such a file is compared anyway: checking a new version against the numbers of the last
    one is what the check is for; the schema (refused when it differs) guards the format.
    """
    recorded = str(doc.get("tool_version", ""))
    if recorded == tool_version:
        return None
    return (
        f"expected numbers were recorded by fahex-analysis {recorded or '?'}, this is "
        f"{tool_version}; comparing anyway (re-record with --write-expected once a change "
        "is intended)"
    )


def _refuse_other_logs(
    path: Path, recorded: Mapping[str, str], given: Mapping[str, str], match_by: str = "content"
) -> None:
    if match_by == "name":
        rec = Counter(recorded.keys())
        got = Counter(given.keys())
    else:
        rec = Counter(v.lower() for v in recorded.values())
        got = Counter(v.lower() for v in given.values())
    if rec == got:
        return

    def key(name: str, digest: str) -> str:
        return name if match_by == "name" else digest.lower()

    new = [name for name, h in sorted(given.items()) if key(name, h) not in rec]
    gone = [name for name, h in sorted(recorded.items()) if key(name, h) not in got]
    parts = [f"recorded from {sum(rec.values())} logs, given {sum(got.values())}"]
    if new:
        parts.append(f"{len(new)} given log(s) not among the recorded ones (e.g. {new[0]})")
    if gone:
        parts.append(f"{len(gone)} recorded log(s) not given (e.g. {gone[0]})")
    if not new and not gone:
        parts.append("the same logs but with different multiplicities")
    raise CheckError(
        f"{path}: refusing to compare metrics of different logs: {'; '.join(parts)}. "
        "Check against the logs it was recorded from, or re-record with --write-expected."
    )


def _close(expected: float | None, got: float | None, rtol: float, atol: float) -> bool:
    if expected is None or got is None:
        return expected is None and got is None
    if math.isinf(expected) or math.isinf(got):
        return expected == got
    return abs(got - expected) <= atol + rtol * abs(expected)


def _as_float(value: object) -> float | None:
    if value is None:
        return None
    v = float(value)  # type: ignore[arg-type]
    return None if math.isnan(v) else v


def check_expected(
    metrics_df: pd.DataFrame,
    path: Path | str,
    *,
    log_hashes: Mapping[str, str],
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    match_logs_by: str = "content",
    document: Mapping[str, Any] | None = None,
) -> CheckResult:
    """Compare every number of ``metrics_df`` with the expected file at ``path``.

    Raises CheckError when the file is unreadable or was recorded from other logs: compared by
    content hash (``match_logs_by="content"``), or by file name (``"name"``: for CI, which flies
    the same seeded campaign again and may get other last bits on another CPU). Missing
    (expected, not computed) and extra rows are drifts too. ``document``: the file's content
    already read by ``read_expected`` (validated up front by the CLI); read from ``path`` if None.
    """
    if match_logs_by not in ("content", "name"):
        raise ConfigError(f"match_logs_by must be 'content' or 'name', got {match_logs_by!r}")
    if not (0 <= rtol < math.inf and 0 <= atol < math.inf):
        raise ConfigError(f"tolerances must be non-negative, got rtol={rtol!r}, atol={atol!r}")
    p = Path(path)
    doc = read_expected(p) if document is None else document
    _refuse_other_logs(p, doc["logs"]["sha256"], log_hashes, match_logs_by)
    expected = {_key(m): m for m in doc["metrics"]}
    got = {_key(m): m for m in _metrics_records(metrics_df)}
    drifts: list[Drift] = []
    # Walk the expected order first, then extras in the frame's canonical order.
    for key, exp in expected.items():
        cur = got.get(key)
        if cur is None:
            drifts.append(Drift(*key, "missing", _as_float(exp["value"]), None))
            continue
        e, g = _as_float(exp["value"]), _as_float(cur["value"])
        if not _close(e, g, rtol, atol):
            drifts.append(Drift(*key, "value", e, g))
        for count in ("n_runs", "n_samples"):
            if count in exp and exp[count] != cur[count]:
                drifts.append(Drift(*key, count, _as_float(exp[count]), _as_float(cur[count])))
    for key, cur in got.items():
        if key not in expected:
            drifts.append(Drift(*key, "extra", None, _as_float(cur["value"])))
    return CheckResult(
        n_compared=len(expected.keys() | got.keys()),
        drifts=tuple(drifts),
        rtol=rtol,
        atol=atol,
        expected_tool_version=str(doc.get("tool_version", "")),
        path=p,
    )


def _num(value: float | None) -> str:
    if value is None:
        return "-"
    return f"{value:.9g}"


def _rel(value: float | None) -> str:
    if value is None:
        return "-"
    if math.isinf(value):
        return "+inf" if value > 0 else "-inf"
    return f"{value * 100:+.3g} %"


def format_diff_table(result: CheckResult | Sequence[Drift], *, limit: int | None = None) -> str:
    """The drifts as an aligned text table (expected, got, relative change), plus a summary."""
    drifts = list(result.drifts if isinstance(result, CheckResult) else result)
    header: tuple[str, ...] = ("experiment", "controller", "condition", "metric", "statistic")
    header += ("kind", "expected", "got", "rel. change")
    shown = drifts if limit is None else drifts[:limit]
    rows = [(*d[:6], _num(d.expected), _num(d.got), _rel(d.relative_change)) for d in shown]
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    numeric = {6, 7, 8}

    def line(cells: Sequence[str]) -> str:
        return "  ".join(
            c.rjust(w) if i in numeric else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    out = [line(header), line(["-" * w for w in widths]), *(line(r) for r in rows)]
    if len(shown) < len(drifts):
        out.append(f"... and {len(drifts) - len(shown)} more")
    if isinstance(result, CheckResult):
        out.append(result.summary())
    return "\n".join(out)
