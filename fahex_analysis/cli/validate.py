"""Argument checks every command makes before any work, so a mistake costs seconds, not minutes.

Each check raises ConfigError (one line naming the option or file and what to do) or returns a
normalised value. Output locations are checked by ``fahex_analysis.atomic``.
"""

from __future__ import annotations

import math
import os
import stat
from collections.abc import Sequence
from pathlib import Path

from fahex_analysis.atomic import describe_os_error, probe_writable
from fahex_analysis.errors import ConfigError, OutputError
from fahex_analysis.identity import LOG_SUFFIXES


def check_jobs(jobs: int) -> int:
    """``--jobs`` must be ≥ 1."""
    if jobs < 1:
        raise ConfigError(f"--jobs must be ≥ 1, got {jobs}")
    return jobs


def check_finite(option: str, value: float, *, low: float, high: float = math.inf,
                 low_open: bool = False, unit: str = "") -> float:  # fmt: skip
    """A finite ``value`` in [low, high] (``low_open``: (low, high]); ConfigError otherwise."""
    below = value <= low if low_open else value < low
    if not math.isfinite(value) or below or value > high:
        bracket = "(" if low_open else "["
        upper = "∞)" if math.isinf(high) else f"{high:g}]"
        suffix = f" {unit}" if unit else ""
        raise ConfigError(
            f"{option} must be a finite number in {bracket}{low:g}, {upper}{suffix}, got {value:g}"
        )
    return value


def _kind(mode: int) -> str:
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "a special file"


def check_input(path: Path, what: str = "log") -> Path:
    """``path`` exists and is a regular file or a folder (a FIFO would block ingest for ever)."""
    try:
        mode = os.stat(path).st_mode  # follows symlinks: a link to a log is a log
    except FileNotFoundError:
        dangling = os.path.lexists(path)
        raise ConfigError(
            f"{path}: {'dangling symbolic link' if dangling else 'no such file or folder'}"
        ) from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot open ({describe_os_error(exc)})") from exc
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise ConfigError(f"{path}: is {_kind(mode)}, not a {what} file or folder")
    return path


def check_inputs(paths: Sequence[Path], what: str = "log") -> list[Path]:
    """``check_input`` on each path, in order."""
    return [check_input(Path(p), what) for p in paths]


def check_config_file(path: Path, option: str) -> Path:
    """An option's file (``--topic-map``, ``--config``) exists and is a regular file."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise ConfigError(f"{option} {path}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot open ({describe_os_error(exc)})") from exc
    if stat.S_ISDIR(mode):
        raise ConfigError(f"{option} {path}: is a folder; give the TOML file")
    if not stat.S_ISREG(mode):
        raise ConfigError(f"{option} {path}: is {_kind(mode)}, not a TOML file")
    return path


def usable_cache_dir(cache_dir: Path | None) -> str | None:
    """None when the ingest cache folder can be created and written; else a warning line.

    The cache is optional: a command that gets a warning runs without it (``--no-cache``).
    """
    from fahex_analysis.ingest.load import default_cache_dir

    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe_writable(folder)
    except OutputError as exc:
        return f"{exc}; continuing without the ingest cache"
    except OSError as exc:
        return (
            f"{folder}: cache folder unusable ({describe_os_error(exc)}); "
            "continuing without the ingest cache"
        )
    return None


__all__ = [
    "check_config_file",
    "check_finite",
    "check_input",
    "check_inputs",
    "check_jobs",
    "usable_cache_dir",
]


def _is_run_folder(path: Path) -> bool:
    """A folder that is one log: a ROS 2 bag (metadata.yaml) or a saved FlightLog."""
    from fahex_analysis.ingest.load import is_saved_flightlog

    return (path / "metadata.yaml").exists() or is_saved_flightlog(path)


def _found_in(folder: Path) -> list[Path]:
    """Logs below ``folder``, sorted: log files, and saved FlightLog folders (not entered)."""
    from fahex_analysis.ingest.load import is_saved_flightlog

    found: list[Path] = []
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        # Hidden folders are staging or replaced copies (``.run.tmp-…``, ``.run.old-…``).
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        runs = sorted(d for d in dirs if is_saved_flightlog(here / d))
        found.extend(here / d for d in runs)
        dirs[:] = sorted(
            d for d in dirs if d not in runs
        )  # a saved run's parquet files are its own
        found.extend(here / f for f in files if Path(f).suffix in LOG_SUFFIXES)
    return sorted(found)


def expand_logs(paths: Sequence[Path]) -> list[Path]:
    """Files as given; folders (other than ROS 2 bag and saved FlightLog folders) searched
    recursively for log files and saved FlightLog folders, sorted."""
    out: list[Path] = []
    for path in paths:
        check_input(path)
        if path.is_dir() and not _is_run_folder(path):
            found = _found_in(path)
            if not found:
                raise ConfigError(
                    f"{path}: no logs ({', '.join(LOG_SUFFIXES)}) and no saved FlightLog "
                    "folders (provenance.json) in this folder"
                )
            out.extend(found)
        else:
            out.append(path)
    return out
