"""The project's import graph, read with ``ast``: no core module may import a stage.

Modules are named as they install (pyproject maps the folders): ``fahex_analysis/**`` is
``fahex_analysis.*``, and the stage folders ``ingest/ replay/ metrics/ report/`` are
``fahex_analysis.ingest`` … ``fahex_analysis.report``.

The rule: the **core** (``fahex_analysis.*`` except the stages and ``fahex_analysis.cli``)
imports no stage. ``fahex_analysis.cli.*`` are the entry points that wire the stages together
and may import any of them. Every import counts: at module level, inside functions and classes
(the lazy imports that keep start-up fast), and under ``if TYPE_CHECKING:`` (a type is a
dependency too); relative imports are resolved.

Run: ``python .ci/import_graph.py [--root DIR] [--quiet] [--stages]``. Prints, for each core
module, the stage modules it imports (expected: none; ``--quiet``: only offending modules) and
exits 1 when any core module imports a stage.
``--stages`` also lists what each stage module imports from the other stages (information only).
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

PACKAGE = "fahex_analysis"
STAGES = ("ingest", "replay", "metrics", "report")
# Entry points: they parse arguments and call into the stages; importing them is their job.
ENTRY_POINTS = (f"{PACKAGE}.cli",)
_SKIP_DIRS = frozenset({"__pycache__", "templates"})


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def is_stage(module: str) -> bool:
    """True for ``fahex_analysis.<stage>`` and its submodules."""
    return any(_within(module, f"{PACKAGE}.{stage}") for stage in STAGES)


def is_core(module: str) -> bool:
    """True for project modules that are neither a stage nor an entry point."""
    return (
        _within(module, PACKAGE)
        and not is_stage(module)
        and not any(_within(module, e) for e in ENTRY_POINTS)
    )


def module_files(root: Path) -> dict[str, Path]:
    """Every project module under ``root`` by its installed name (``fahex_analysis.ingest.x``)."""
    folders = {PACKAGE: root / PACKAGE} | {f"{PACKAGE}.{s}": root / s for s in STAGES}
    out: dict[str, Path] = {}
    for package, folder in folders.items():
        if not folder.is_dir():
            continue
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder)
            if _SKIP_DIRS.intersection(rel.parts[:-1]):
                continue
            parts = [*rel.parts[:-1], rel.stem]
            if parts[-1] == "__init__":
                parts.pop()
            name = ".".join([package, *parts])
            # A stage folder inside fahex_analysis/ would shadow the mapping; the folder wins.
            if package == PACKAGE and is_stage(name):
                continue
            out[name] = path
    return out


def _resolve(module: str, is_package: bool, level: int, target: str | None) -> str:
    """The absolute name of ``from <level dots><target> import …`` written in ``module``."""
    parts = module.split(".")
    base = parts if is_package else parts[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join([*base, *([target] if target else [])])


def imports_of(path: Path, module: str) -> set[str]:
    """Every module ``path`` (named ``module``) imports, anywhere in its body.

    ``from a import b`` counts as ``a`` and as ``a.b`` (``b`` may be a submodule), so
    ``from fahex_analysis import ingest`` is caught as an import of the stage.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _resolve(module, is_package, node.level, node.module)
            else:
                base = node.module or ""
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
    return found


def _module_named(name: str, known: Iterable[str]) -> str:
    """The longest known module that ``name`` is or lies inside (``a.b.func`` → ``a.b``)."""
    known = set(known)
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        prefix = ".".join(parts[:n])
        if prefix in known:
            return prefix
    return name


def import_graph(root: Path) -> dict[str, set[str]]:
    """Project module → the project modules it imports (names inside a module mapped to it)."""
    files = module_files(root)
    return {
        name: {_module_named(m, files) for m in imports_of(path, name) if _within(m, PACKAGE)}
        for name, path in files.items()
    }


def core_violations(graph: Mapping[str, Iterable[str]]) -> dict[str, list[str]]:
    """Core module → the stage modules it imports (only modules with at least one)."""
    out: dict[str, list[str]] = {}
    for module, targets in graph.items():
        if not is_core(module):
            continue
        bad = _collapse(t for t in targets if is_stage(t))
        if bad:
            out[module] = bad
    return out


def _collapse(names: Iterable[str]) -> list[str]:
    """Sorted names without those implied by a longer one (``a.b`` for ``a.b.c``)."""
    unique = sorted(set(names))
    return [n for n in unique if not any(o.startswith(n + ".") for o in unique)]


def _stage_rank(module: str) -> int:
    """Position of a stage module's stage in the data flow (ingest 0 … report 3)."""
    return next(i for i, s in enumerate(STAGES) if _within(module, f"{PACKAGE}.{s}"))


def report(root: Path, *, stages: bool = False, quiet: bool = False) -> tuple[list[str], int]:
    """The lines to print and the exit code (1 when a core module imports a stage).

    ``quiet``: only the offending modules and the verdict.
    """
    graph = import_graph(root)
    bad = core_violations(graph)
    lines = [f"core modules (fahex_analysis minus {', '.join(STAGES)} and cli) → stage imports:"]
    for module in sorted(m for m in graph if is_core(m)):
        if not quiet or module in bad:
            lines.append(f"  {module}: {', '.join(bad[module]) if module in bad else 'none'}")
    n_core = sum(1 for m in graph if is_core(m))
    if stages:
        lines.append("stage modules → other stages (information):")
        for module in sorted(m for m in graph if is_stage(m)):
            rank = _stage_rank(module)
            other = _collapse(t for t in graph[module] if is_stage(t) and _stage_rank(t) != rank)
            if other:
                lines.append(f"  {module}: {', '.join(other)}")
                upward = [t for t in other if _stage_rank(t) > rank]
                if upward:
                    lines.append(f"    upward, against {' → '.join(STAGES)}: {', '.join(upward)}")
    if bad:
        lines.append(f"FAIL: {len(bad)} of {n_core} core modules import a stage")
        return lines, 1
    lines.append(f"ok: none of {n_core} core modules imports a stage")
    return lines, 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print the core modules' stage imports; exit 1 on any."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--root",
        type=Path,
        default=Path(__file__).resolve().parents[1],
        help="repository root (default: this script's repository)",
    )
    parser.add_argument(
        "--quiet", action="store_true", help="print only offending modules and the verdict"
    )
    parser.add_argument(
        "--stages", action="store_true", help="also list imports between stages (information)"
    )
    args = parser.parse_args(argv)
    lines, code = report(args.root, stages=args.stages, quiet=args.quiet)
    print("\n".join(lines))
    return code


if __name__ == "__main__":
    sys.exit(main())
