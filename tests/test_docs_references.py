"""Every reference to the project's own documentation resolves; nothing cites the external spec.

What counts as a reference:

- ``docs/<page>.md`` and ``docs/<page>.md#<anchor>`` anywhere in the code (``*.py`` of the
  package, the stages, tests, benchmarks and CI scripts), the report templates, the vehicle TOML,
  the README and the docs pages, resolved from the repository root;
- in Markdown files, every relative link target ``[text](target)``, resolved from the file's
  folder (``#anchor`` alone: the same page); targets without an anchor must exist (any file);
- the ``definition`` ids the metrics stage and the report write into metrics.json
  (``metrics.campaign.DEFINITIONS``, ``report.definitions``), imported, without running a report;
- the tests a docs page names as pinning a convention (`` `test_x.py::test_y` ``, with
  `` `::test_z` `` continuing the last file named on the same line).

**Anchor rule**: an anchor exists only where a page declares it explicitly with
``<a id="NAME"></a>`` (GitHub and other Markdown renderers link ``#NAME`` to it). Heading slugs
do not count, so a heading can be reworded without breaking a link held by code, by a
metrics.json written last year, or by another page. Anchors are unique per page.

Also refused: a bare page name of the docs or of the external spec (``metrics.md#signals``,
``spec control.md §3``) — write ``docs/metrics.md#…`` — and any mention of ``shared/spec`` or
``spec/<page>.md``: the repository must stand alone.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
THIS = Path(__file__).resolve()

CODE_DIRS = (
    "fahex_analysis",
    "ingest",
    "replay",
    "metrics",
    "report",
    "tests",
    "benchmarks",
    ".ci",
)
# Page names of the external specification, which the code used to cite without a folder.
SPEC_PAGES = ("overview", "platform", "control", "experiments", "logs", "metrics", "report")

ANCHOR_DECL = re.compile(r"""<a\s+id\s*=\s*"([^"]+)"\s*>""")
DOC_REF = re.compile(r"(?<![\w.-])docs/([A-Za-z0-9_-]+\.md)(?:#([A-Za-z0-9_-]+))?")
MD_LINK = re.compile(r"\[(?:[^\]\n]*)\]\(([^)\s]+)\)")
SPEC_REF = re.compile(r"shared/spec|(?<![\w.])spec/\w+\.md|\bspec:?\s+\w+\.md")
PINNED = re.compile(r"`(?:tests/)?(?P<file>test_\w+\.py)?(?:::(?P<test>test_\w+))?`")
FENCE = re.compile(r"^\s*```")


def _unqualified_pattern() -> re.Pattern[str]:
    names = sorted({p.stem for p in DOCS.glob("*.md")} | set(SPEC_PAGES))
    return re.compile(rf"(?<![\w/.-])({'|'.join(map(re.escape, names))})\.md\b")


@functools.cache
def declared_anchors(page: Path) -> tuple[str, ...]:
    """The explicit anchors of a Markdown page, in order (duplicates kept)."""
    return tuple(ANCHOR_DECL.findall(page.read_text(encoding="utf-8")))


def resolve(page: Path, anchor: str | None) -> str | None:
    """None when ``page`` (and ``anchor`` on it) exists, else what is wrong."""
    if not page.exists():
        return f"{page.relative_to(ROOT) if page.is_relative_to(ROOT) else page} does not exist"
    if anchor is None:
        return None
    if page.suffix != ".md" or anchor not in declared_anchors(page):
        return f'{page.relative_to(ROOT)} has no anchor <a id="{anchor}">'
    return None


def _lines_outside_fences(text: str) -> Iterator[tuple[int, str]]:
    """(line number, line) of a Markdown text, skipping fenced code blocks."""
    inside = False
    for number, line in enumerate(text.splitlines(), start=1):
        if FENCE.match(line):
            inside = not inside
            continue
        if not inside:
            yield number, line


def _pinned_test_problems(text: str, label: str) -> list[str]:
    out: list[str] = []
    for number, line in _lines_outside_fences(text):
        current: str | None = None
        for match in PINNED.finditer(line):
            file, test = match["file"], match["test"]
            if file is None and test is None:
                continue
            current = file or current
            where = f"{label}:{number}"
            if current is None:
                out.append(f"{where}: `::{test}` without a test file named before it")
                continue
            path = ROOT / "tests" / current
            if not path.exists():
                out.append(f"{where}: tests/{current} does not exist")
            elif test is not None and not re.search(
                rf"^\s*(?:async\s+)?def {test}\b", path.read_text(encoding="utf-8"), re.M
            ):
                out.append(f"{where}: tests/{current} has no test {test}")
    return out


def reference_problems(text: str, origin: Path, *, markdown: bool) -> list[str]:
    """Every broken or forbidden documentation reference in ``text`` (``origin``: its file)."""
    label = str(origin.relative_to(ROOT)) if origin.is_relative_to(ROOT) else str(origin)
    out: list[str] = []
    lines = text.splitlines()
    unqualified = _unqualified_pattern()
    for number, line in enumerate(lines, start=1):
        where = f"{label}:{number}"
        for match in DOC_REF.finditer(line):
            problem = resolve(DOCS / match[1], match[2])
            if problem:
                out.append(f"{where}: {match[0]}: {problem}")
        if SPEC_REF.search(line):
            out.append(
                f"{where}: cites the external spec ({SPEC_REF.search(line)[0]!r}); cite docs/"
            )
        plain = line
        if markdown:
            for match in MD_LINK.finditer(line):
                target = match[1]
                if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, mailto:, …
                    continue
                path_part, _, anchor = target.partition("#")
                page = (origin.parent / path_part).resolve() if path_part else origin
                problem = resolve(page, anchor or None)
                if problem:
                    out.append(f"{where}: link ({target}): {problem}")
            plain = MD_LINK.sub("", line)
        for match in unqualified.finditer(plain):
            out.append(f"{where}: bare '{match[0]}': write docs/{match[1]}.md (from the root)")
    if markdown:
        out.extend(_pinned_test_problems(text, label))
    return out


def scanned_files() -> list[Path]:
    """The code, templates, config, README and docs pages whose references are checked."""
    files = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
    for folder in CODE_DIRS:
        files += sorted((ROOT / folder).rglob("*.py"))
    files += sorted((ROOT / "report" / "templates").glob("*"))
    files += sorted((ROOT / "data" / "vehicle").glob("*.toml"))
    return [f for f in files if f.is_file() and f.resolve() != THIS]


# --- the checks ---------------------------------------------------------------------------------


def test_every_reference_in_code_and_docs_resolves() -> None:
    files = scanned_files()
    assert len(files) > 50  # the scan is not vacuous
    problems: list[str] = []
    n_refs = 0
    for path in files:
        text = path.read_text(encoding="utf-8")
        n_refs += len(DOC_REF.findall(text))
        problems += reference_problems(text, path, markdown=path.suffix == ".md")
    assert not problems, "broken documentation references:\n" + "\n".join(problems)
    assert n_refs >= 25  # docstrings, comments and README cite docs/ pages


def test_the_six_pages_exist_and_anchors_are_unique() -> None:
    for name in ("metrics", "control", "logs", "platform", "report", "experiments", "conventions"):
        page = DOCS / f"{name}.md"
        assert page.exists(), page
        anchors = declared_anchors(page)
        assert anchors, f"{page} declares no <a id> anchor"
        dupes = sorted({a for a in anchors if anchors.count(a) > 1})
        assert not dupes, f"{page}: anchors declared twice: {dupes}"


def test_definition_ids_of_metrics_json_resolve() -> None:
    """The ids of metrics.json: the metrics stage's table (its ``campaign`` entry) and the report's
    definitions (every row's ``definition`` / ``statistic_definition`` is one of their ids)."""
    from fahex_analysis.metrics.campaign import DEFINITIONS, METRICS, STATISTICS
    from fahex_analysis.report.definitions import METRIC_DEFINITIONS, STATISTIC_DEFINITIONS

    # Every metric and statistic the metrics stage emits has an id, and the report states a
    # definition for every metric.
    assert set(METRICS) | set(STATISTICS) <= set(DEFINITIONS)
    assert set(METRICS) <= set(METRIC_DEFINITIONS)
    ids = set(DEFINITIONS.values())
    ids |= {d.id for d in (*METRIC_DEFINITIONS.values(), *STATISTIC_DEFINITIONS.values())}

    problems = []
    for ident in sorted(ids):
        match = DOC_REF.fullmatch(ident)
        if match is None or match[2] is None:
            problems.append(f"{ident!r} is not a docs/<page>.md#<anchor> id")
            continue
        problem = resolve(DOCS / match[1], match[2])
        if problem:
            problems.append(f"{ident!r}: {problem}")
    assert not problems, "\n".join(problems)
    assert len(ids) >= 8  # one id per group of definitions, not one catch-all


# --- the checker can fail -----------------------------------------------------------------------


def test_checker_flags_broken_and_forbidden_references() -> None:
    origin = ROOT / "metrics" / "synthetic.py"
    bad = {
        '"""See docs/metrics.md#no-such-anchor."""': "no anchor",
        "# layout in docs/no_such_page.md": "does not exist",
        'ID = "metrics.md#signals"': "bare 'metrics.md'",
        "# spec control.md §3": "external spec",
        "# see ../shared/spec/logs.md": "external spec",
        "# heading slugs are not anchors: docs/metrics.md#error-signals": "no anchor",
    }
    for line, expected in bad.items():
        problems = reference_problems(line, origin, markdown=False)
        assert problems and expected in problems[0], (line, problems)
    good = "docs/metrics.md#position-error, docs/control.md, README.md, metrics.csv, report.tex"
    assert reference_problems(good, origin, markdown=False) == []


def test_checker_flags_broken_markdown_links_and_pins() -> None:
    page = DOCS / "metrics.md"  # synthetic text, as if written on this page
    bad = {
        "[x](metrics.md#nowhere)": "no anchor",
        "[x](gone.md)": "does not exist",
        "[x](#not-on-this-page)": "no anchor",
        "| pinned by `test_metrics.py::test_that_does_not_exist` |": "has no test",
        "| pinned by `test_nothing_here.py::test_x` |": "does not exist",
        "| pinned by `::test_orphan` |": "without a test file",
    }
    for line, expected in bad.items():
        problems = reference_problems(line, page, markdown=True)
        assert problems and expected in problems[0], (line, problems)
    good = (
        "[signals](metrics.md#signals), [README](../README.md), "
        "[toml](../data/vehicle/fahex.toml), "
        "`test_metrics.py::test_known_roll_and_pitch_error`, `::test_evaluation_window_fallback`"
    )
    assert reference_problems(good, page, markdown=True) == []


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ('"metrics.md#signals"', '"docs/metrics.md#position-error"'),
        (
            '"metrics.md#over-repeated-runs-the-papers-norm--std-over-10-runs"',
            '"docs/metrics.md#pooled"',
        ),
    ],
)
def test_old_definition_ids_are_flagged(old: str, new: str) -> None:
    """The ids metrics.json carried before docs/metrics.md existed fail; their successors pass."""
    origin = ROOT / "metrics" / "campaign.py"
    assert reference_problems(old, origin, markdown=False)
    assert reference_problems(new, origin, markdown=False) == []
