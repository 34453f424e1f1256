"""Which ROS topic carries which signal, and which message types are accepted for each.

The defaults are the lab's recorder layout (``docs/logs.md#topics``); a config file can rename any
entry with a ``[topics]`` TOML table. When a topic is absent from a log, readers look for the signal
by message type instead (``ACCEPTED_TYPES``), which is how foreign logs (other topic names) ingest.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from pathlib import Path

from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import REQUIRED_TABLES


@dataclass(frozen=True)
class TopicMap(Mapping[str, str]):
    """Topic name per table; also a read-only mapping ``table -> topic``."""

    pose: str = "/vrpn_mocap/fahex/pose"
    imu: str = "/fahex/imu"
    esc: str = "/fahex/esc"
    state: str = "/fahex/odometry"
    setpoint: str = "/fahex/setpoint"
    controller: str = "/fahex/controller"
    events: str = "/fahex/events"
    sim_state: str = "/sim/state"
    sim_wrench: str = "/sim/wrench"

    def __getitem__(self, table: str) -> str:
        if table not in _TABLES:
            raise KeyError(table)
        value: str = getattr(self, table)
        return value

    def __iter__(self) -> Iterator[str]:
        return iter(_TABLES)

    def __len__(self) -> int:
        return len(_TABLES)

    def table_of(self, topic: str) -> str | None:
        """The table a topic feeds, or None."""
        for table in _TABLES:
            if getattr(self, table) == topic:
                return table
        return None


_TABLES: tuple[str, ...] = tuple(f.name for f in fields(TopicMap))

# Message types accepted per table, preferred first (docs/logs.md#accepted-types). Only types the
# readers convert are listed; searching by type picks the first topic carrying the most preferred
# type.
ACCEPTED_TYPES: dict[str, tuple[str, ...]] = {
    "pose": (
        "geometry_msgs/msg/PoseStamped",
        "geometry_msgs/msg/TransformStamped",
        "nav_msgs/msg/Odometry",
    ),
    "imu": ("sensor_msgs/msg/Imu", "px4_msgs/msg/SensorCombined"),
    "esc": ("fahex_msgs/msg/EscTelemetry", "px4_msgs/msg/EscStatus"),
    "state": ("nav_msgs/msg/Odometry", "px4_msgs/msg/VehicleOdometry"),
    "setpoint": ("geometry_msgs/msg/PoseStamped",),
    "controller": ("fahex_msgs/msg/ControllerState",),
    "events": ("fahex_msgs/msg/Event",),
    "sim_state": ("nav_msgs/msg/Odometry",),
    "sim_wrench": ("geometry_msgs/msg/WrenchStamped",),
}

# Tables never searched by type: a stray PoseStamped is not a setpoint, and ground truth only
# counts on its own topic.
NOT_BY_TYPE: frozenset[str] = frozenset({"setpoint", "sim_state", "sim_wrench"})

REQUIRED: tuple[str, ...] = REQUIRED_TABLES


def load_topic_map(path: Path | None) -> TopicMap:
    """TopicMap from the ``[topics]`` table of a TOML file; the defaults when ``path`` is None.

    Raises ConfigError naming the file for unreadable TOML, unknown keys or non-string values.
    """
    if path is None:
        return TopicMap()
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read topic map: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from exc
    section = doc.get("topics", {})
    if not isinstance(section, dict):
        raise ConfigError(f'{path}: [topics] must be a table of table = "/topic" entries')
    unknown = sorted(set(section) - set(_TABLES))
    if unknown:
        raise ConfigError(
            f"{path}: unknown [topics] keys {', '.join(unknown)}; known: {', '.join(_TABLES)}"
        )
    bad = sorted(k for k, v in section.items() if not isinstance(v, str) or not v.startswith("/"))
    if bad:
        raise ConfigError(f"{path}: [topics] values must be topic names starting with '/': {bad}")
    return TopicMap(**section)


def topic_map_from(mapping: Mapping[str, str]) -> TopicMap:
    """TopicMap with the entries of ``mapping`` replacing the defaults (ConfigError if unknown)."""
    unknown = sorted(set(mapping) - set(_TABLES))
    if unknown:
        raise ConfigError(
            f"unknown topic map keys {', '.join(unknown)}; known: {', '.join(_TABLES)}"
        )
    return TopicMap(**dict(mapping))
