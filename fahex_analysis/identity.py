"""The run-identity grammar: which experiments, controllers, conditions and run numbers exist.

One rule for every place an identity comes from — MCAP ``fahex_run`` metadata, file names
(``exp1_geo_cf0.5_run03.mcap``), manifests and saved FlightLogs: the experiment is one of
``EXPERIMENTS``, the controller one of ``CONTROLLERS``, the condition one of that experiment's
``CONDITIONS``, the run number an integer in 1..``MAX_RUN``. A ``RunId`` cannot be built
otherwise, so its ``stem`` is always a short, plain file name (no ``/``, ``..``, NUL or control
character) and its fields are safe in a CSV cell. Identities that break the rule raise
``RunIdentityError`` naming the offending value; ingest turns that into a warning naming the file
and ignores the identity (see ``docs/logs.md``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from fahex_analysis.errors import RunIdentityError

CONTROLLERS = ("geo", "indi")
EXPERIMENTS = ("exp1", "exp2", "exp3", "exp4", "exp5")
CONDITIONS: dict[str, tuple[str, ...]] = {
    "exp1": ("nominal", "cf0.5"),
    "exp2": ("nominal",),
    "exp3": ("nominal", "gust"),
    "exp4": ("500hz", "250hz", "125hz", "62.5hz", "50hz"),
    "exp5": ("noise0", "noise1", "noise3", "noise7", "noise15", "noise31"),
}
# Campaigns fly tens of runs per case; the bound keeps stems short and numbers sane.
MAX_RUN = 9999

# File suffixes of the log formats ingest reads (it picks the reader by content, not by these).
LOG_SUFFIXES = (".mcap", ".bag", ".tlog", ".bin", ".ulg", ".db3")

# The metadata keys of an identity, and the prefixes under which other writers put them.
IDENTITY_KEYS = ("experiment", "controller", "condition", "run")
_METADATA_PREFIXES = ("", "fahex_run.", "fahex_run/")

# Anything shaped like a run name; the known values are checked afterwards, so that a name
# that *claims* to be a run (``exp1_pid_nominal_run01``) is reported, not silently unnamed.
_RUN_NAME_SHAPE = re.compile(
    r"exp[0-9]+_(?P<controller>[^_]+)_(?P<condition>.+)_run(?P<run>[0-9]+)", re.ASCII
)
_RUN_NUMBER = re.compile(r"[0-9]{1,9}", re.ASCII)
_QUOTE_LIMIT = 40


def quote(value: object) -> str:
    """``value`` for a message: repr (control characters escaped), cut to a few dozen chars."""
    if not isinstance(value, str):
        text = repr(value)
        return text if len(text) <= _QUOTE_LIMIT else text[:_QUOTE_LIMIT] + "…"
    if len(value) > _QUOTE_LIMIT:
        return repr(value[:_QUOTE_LIMIT]) + f"… ({len(value)} characters)"
    return repr(value)


def _run_number(value: object) -> int:
    """The run number of ``value`` (int, or ASCII digits); RunIdentityError otherwise."""
    if isinstance(value, bool):  # bool is an int; True is no run number
        raise RunIdentityError(f"run {quote(value)} is not a run number")
    if isinstance(value, int):
        number = value
    elif isinstance(value, str) and _RUN_NUMBER.fullmatch(value):
        number = int(value)
    else:
        raise RunIdentityError(f"run {quote(value)} is not a run number (1..{MAX_RUN})")
    if not 1 <= number <= MAX_RUN:
        raise RunIdentityError(f"run {number} is outside 1..{MAX_RUN}")
    return number


def check_identity(experiment: object, controller: object, condition: object, run: object) -> None:
    """Raise RunIdentityError naming the first field that breaks the grammar."""
    if not isinstance(experiment, str) or experiment not in EXPERIMENTS:
        raise RunIdentityError(
            f"experiment {quote(experiment)} is not one of {', '.join(EXPERIMENTS)}"
        )
    if not isinstance(controller, str) or controller not in CONTROLLERS:
        raise RunIdentityError(
            f"controller {quote(controller)} is not one of {', '.join(CONTROLLERS)}"
        )
    if not isinstance(condition, str) or condition not in CONDITIONS[experiment]:
        raise RunIdentityError(
            f"condition {quote(condition)} is not one of {experiment}'s "
            f"({', '.join(CONDITIONS[experiment])})"
        )
    _run_number(run)


@dataclass(frozen=True, order=True)
class RunId:
    """Identity of one run: (experiment, controller, condition, run index ≥ 1).

    Construction checks the grammar (``RunIdentityError``, a ``ConfigError``); use ``parse``
    for values read from files (it also accepts the run number as digits).
    """

    experiment: str
    controller: str
    condition: str
    run: int

    def __post_init__(self) -> None:
        check_identity(self.experiment, self.controller, self.condition, self.run)
        if not isinstance(self.run, int) or isinstance(self.run, bool):
            raise RunIdentityError(f"run {quote(self.run)} is not an integer")

    @property
    def stem(self) -> str:
        """File stem as the spec names logs, e.g. ``exp1_geo_cf0.5_run03``."""
        return f"{self.experiment}_{self.controller}_{self.condition}_run{self.run:02d}"

    @property
    def case(self) -> tuple[str, str, str]:
        """The grouping key (experiment, controller, condition)."""
        return (self.experiment, self.controller, self.condition)

    @property
    def has_load(self) -> bool:
        """The run carries experiment 2's suspended load (every run of that experiment)."""
        return self.experiment == "exp2"

    @property
    def has_gust(self) -> bool:
        """The fan blows (experiment 3's gust condition; its no-gust runs have no fan)."""
        return self.experiment == "exp3" and self.condition == "gust"

    @classmethod
    def parse(cls, experiment: object, controller: object, condition: object, run: object) -> RunId:
        """A RunId from values read from a file (run as int or digits); RunIdentityError."""
        check_identity(experiment, controller, condition, run)
        return cls(str(experiment), str(controller), str(condition), _run_number(run))

    @classmethod
    def from_stem(cls, stem: str) -> RunId:
        """Parse ``exp<N>_<controller>_<condition>_run<NN>``; else RunIdentityError."""
        match = _RUN_NAME_SHAPE.fullmatch(stem)
        if match is None:
            raise RunIdentityError(
                f"{quote(stem)} is not a run name like 'exp1_geo_cf0.5_run03' "
                "(exp<N>_<geo|indi>_<condition>_run<NN>)"
            )
        experiment = stem.split("_", 1)[0]
        return cls.parse(experiment, match["controller"], match["condition"], match["run"])

    @classmethod
    def try_from_path(cls, path: Path) -> RunId | None:
        """Run identity from a file name, or None when the name does not fit the grammar."""
        try:
            return cls.from_stem(log_stem(path))
        except RunIdentityError:
            return None


def log_stem(path: Path) -> str:
    """A log's name without its log suffix: ``a/run01.mcap`` → ``run01``; other names kept whole.

    Only the known suffixes (``LOG_SUFFIXES``) are cut, so ``exp1_geo_cf0.5_run03`` (a bag
    folder) is not mistaken for a file with the suffix ``.5_run03``.
    """
    name = path.name
    for suffix in LOG_SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def run_id_from_name(path: Path) -> RunId | None:
    """Identity claimed by a file name; None when the name is not shaped like a run name.

    A name shaped like one whose values break the grammar (``exp9_geo_nominal_run01``,
    ``exp1_pid_nominal_run01``, ``…_run00``) raises RunIdentityError.
    """
    stem = log_stem(path)
    if _RUN_NAME_SHAPE.fullmatch(stem) is None:
        return None
    return RunId.from_stem(stem)


def run_id_from_metadata(metadata: Mapping[str, str]) -> RunId | None:
    """Identity from ``fahex_run`` metadata; None when it has no identity keys at all.

    Keys are ``experiment``, ``controller``, ``condition``, ``run``, bare or prefixed with
    ``fahex_run.``/``fahex_run/``. Incomplete or ungrammatical identities raise RunIdentityError.
    """
    partial: list[str] = []
    for prefix in _METADATA_PREFIXES:
        keys = [prefix + k for k in IDENTITY_KEYS]
        present = [k for k in keys if k in metadata]
        if len(present) == len(keys):
            return RunId.parse(*(metadata[k] for k in keys))
        partial.extend(present)
    if partial:
        raise RunIdentityError(
            f"incomplete identity (has {', '.join(quote(k) for k in partial)}; needs "
            f"{', '.join(IDENTITY_KEYS)})"
        )
    return None
