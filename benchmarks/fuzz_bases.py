"""Base logs for ``bench_fuzz.py``: one small, valid log per variant of every input format.

Built in a scratch folder from fixed seeds (independent of the fuzz seed), so the same bases come
out on every run: MCAP, the tlog and the ROS 1/ROS 2 bags from ``random_run_tables`` through the
project's own writers (the simulator's ``write_result`` for the MCAP + tlog pair, ``rosbags``
writers for the bags), plus the real files of ``../shared/reallogs`` when that folder exists —
small ones whole, large ones as a prefix (DataFlash and tlog are record streams, so a prefix is a
valid, shorter log).
"""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from fahex_analysis.flightlog import RunId

if TYPE_CHECKING:
    import pandas as pd

FORMATS = ("mcap", "ros1", "ros2", "tlog", "dataflash", "ulog")
START_NS = 1_700_000_000 * 1_000_000_000  # wall-clock start of the synthetic runs [ns]
DURATION_S = 1.0  # seconds of synthetic flight per base: every table, > 50 IMU samples, quick
RUN = RunId("exp2", "indi", "nominal", 1)
SMALL_CHUNK = 64 * 1024  # several chunks per synthetic MCAP/bag, so chunk-level damage is local

# Real logs: (file, format, prefix bytes or None for the whole file). The ardrone bag (3.3 MB,
# 25k IMU messages, ~6 s per read) is left out to keep a case near one second.
REAL_LOGS: tuple[tuple[str, str, int | None], ...] = (
    ("crab-loadcell-servo-ros2jazzy.mcap", "mcap", None),
    ("bintel-mocap-visionpose-2019-05-03.bag", "ros1", None),
    ("eaics-plane385-cube-bench.tlog", "tlog", 100_000),
    ("dkla-copter33-pixhawk-log171.bin", "dataflash", 150_000),
    ("pyulog-cubeorange-vtol-small.ulg", "ulog", None),
    ("SITL-pyulog-px4events-escstatus.ulg", "ulog", None),
)


class Base(NamedTuple):
    """One valid log to mutate: ``path`` is what ingest is given, ``target`` the file mutated.

    For a ROS 2 bag ``path`` is the bag folder and ``target`` its storage file; otherwise both
    are the same file.
    """

    format: str
    name: str
    path: Path
    target: Path
    sha256: str


def reallogs_dir() -> Path:
    """``../shared/reallogs`` beside the repository root (may not exist)."""
    return Path(__file__).resolve().parents[1].parent / "shared" / "reallogs"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _base(fmt: str, name: str, path: Path, target: Path | None = None) -> Base:
    target = path if target is None else target
    return Base(fmt, name, path, target, _sha256(target))


def _tables() -> dict[str, pd.DataFrame]:
    from fahex_analysis.logformat.samples import random_run_tables

    return random_run_tables(np.random.default_rng(0), DURATION_S)


def _sim_pair(folder: Path, tables: dict[str, pd.DataFrame]) -> None:
    """MCAP + tlog through the simulator's own writer (``fahex-sim --tlog`` without flying)."""
    from fahex_analysis.sim.campaign import write_result

    result: Any = SimpleNamespace(
        spec=SimpleNamespace(run=RUN), tables=tables, metadata={"seed": "0"}, start_ns=START_NS
    )
    write_result(result, folder / f"{RUN.stem}.mcap", write_tlog=True)


def _stamp_ns(t_s: Any) -> int:
    """Wall-clock stamp [ns] of a table time ``t_s`` [s]."""
    return START_NS + round(float(t_s) * 1e9)


def _ros_messages(
    typestore: Any, tables: dict[str, pd.DataFrame]
) -> list[tuple[str, str, int, Any]]:
    """(topic, msgtype, stamp ns, message) of the imu, pose and state tables, in time order."""
    types = typestore.types
    Time, Header = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/Header"]
    Vector3, Quaternion = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Quaternion"]
    Point, Pose = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Pose"]
    ros1 = "seq" in {f[0] for f in typestore.fielddefs["std_msgs/msg/Header"][1]}

    def header(t_ns: int, frame: str) -> Any:
        stamp = Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        return Header(seq=0, stamp=stamp, frame_id=frame) if ros1 else Header(stamp, frame)

    def quat(row: Any) -> Any:
        return Quaternion(x=row.qx, y=row.qy, z=row.qz, w=row.qw)

    cov9, cov36 = np.zeros(9), np.zeros(36)
    out: list[tuple[str, str, int, Any]] = []
    for row in tables["imu"].itertuples():
        t_ns = _stamp_ns(row.t)
        msg = types["sensor_msgs/msg/Imu"](
            header=header(t_ns, "imu"),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=cov9,
            angular_velocity=Vector3(x=row.gx, y=row.gy, z=row.gz),
            angular_velocity_covariance=cov9,
            linear_acceleration=Vector3(x=row.ax, y=row.ay, z=row.az),
            linear_acceleration_covariance=cov9,
        )
        out.append(("/fahex/imu", "sensor_msgs/msg/Imu", t_ns, msg))
    for row in tables["pose"].itertuples():
        t_ns = _stamp_ns(row.t)
        pose = Pose(position=Point(x=row.x, y=row.y, z=row.z), orientation=quat(row))
        msg = types["geometry_msgs/msg/PoseStamped"](header=header(t_ns, "map"), pose=pose)
        out.append(("/vrpn_mocap/fahex/pose", "geometry_msgs/msg/PoseStamped", t_ns, msg))
    for row in tables["state"].iloc[::5].itertuples():  # 100 Hz is plenty for a fuzz base
        t_ns = _stamp_ns(row.t)
        pose = Pose(position=Point(x=row.x, y=row.y, z=row.z), orientation=quat(row))
        twist = types["geometry_msgs/msg/Twist"](
            linear=Vector3(x=row.vx, y=row.vy, z=row.vz),
            angular=Vector3(x=row.wx, y=row.wy, z=row.wz),
        )
        msg = types["nav_msgs/msg/Odometry"](
            header=header(t_ns, "map"),
            child_frame_id="base_link",
            pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov36),
            twist=types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov36),
        )
        out.append(("/fahex/odometry", "nav_msgs/msg/Odometry", t_ns, msg))
    out.sort(key=lambda m: m[2])
    return out


def _write_ros1(path: Path, tables: dict[str, pd.DataFrame], compression: str) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    writer = Writer(path)
    writer.chunk_threshold = SMALL_CHUNK
    if compression != "none":
        writer.set_compression(Writer.CompressionFormat[compression.upper()])
    connections: dict[str, Any] = {}
    with writer:
        for topic, msgtype, t_ns, msg in _ros_messages(store, tables):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], t_ns, store.serialize_ros1(msg, msgtype))


def _write_ros2(folder: Path, tables: dict[str, pd.DataFrame], storage: str) -> Path:
    """A ROS 2 bag folder; returns its storage file (``.db3`` or ``.mcap``)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    connections: dict[str, Any] = {}
    with Writer(folder, version=8, storage_plugin=plugin) as writer:
        for topic, msgtype, t_ns, msg in _ros_messages(store, tables):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], t_ns, store.serialize_cdr(msg, msgtype))
    (storage_file,) = (p for p in folder.iterdir() if p.suffix in (".db3", ".mcap"))
    return storage_file


def _synthetic(root: Path, formats: Sequence[str]) -> list[Base]:
    from fahex_analysis.logformat.mcap_writer import write_run_mcap

    tables = _tables()
    bases: list[Base] = []
    if "mcap" in formats or "tlog" in formats:
        sim = root / "sim"
        sim.mkdir()
        _sim_pair(sim, tables)
        if "mcap" in formats:
            bases.append(_base("mcap", "sim-zstd", sim / f"{RUN.stem}.mcap"))
        if "tlog" in formats:
            bases.append(_base("tlog", "sim", sim / f"{RUN.stem}.tlog"))
    if "mcap" in formats:
        for compression in ("lz4", "none"):
            folder = root / f"mcap-{compression}"
            folder.mkdir()
            path = folder / f"{RUN.stem}.mcap"
            write_run_mcap(
                path,
                tables,
                run=RUN,
                metadata={"seed": "0"},
                start_ns=START_NS,
                compression=compression,
                chunk_size=SMALL_CHUNK,
            )
            bases.append(_base("mcap", f"lib-{compression}-chunked", path))
    if "ros1" in formats:
        for compression in ("none", "bz2", "lz4"):
            folder = root / f"ros1-{compression}"
            folder.mkdir()
            path = folder / f"{RUN.stem}.bag"
            _write_ros1(path, tables, compression)
            bases.append(_base("ros1", f"rosbags-{compression}", path))
    if "ros2" in formats:
        for storage in ("sqlite3", "mcap"):
            folder = root / f"ros2-{storage}" / RUN.stem
            folder.parent.mkdir()
            target = _write_ros2(folder, tables, storage)
            bases.append(_base("ros2", f"rosbags-{storage}", folder, target))
    return bases


def _real(
    root: Path, formats: Sequence[str], reallogs: Path, say: Callable[[str], None]
) -> list[Base]:
    bases: list[Base] = []
    for name, fmt, prefix in REAL_LOGS:
        if fmt not in formats:
            continue
        source = reallogs / name
        if not source.is_file():
            say(f"bench_fuzz: {source} absent; skipped")
            continue
        folder = root / f"real-{Path(name).stem}"
        folder.mkdir()
        path = folder / name
        if prefix is None:
            shutil.copyfile(source, path)
        else:
            with source.open("rb") as stream:
                path.write_bytes(stream.read(prefix))
        label = Path(name).stem if prefix is None else f"{Path(name).stem}[:{prefix}]"
        bases.append(_base(fmt, f"real:{label}", path))
    return bases


def build_bases(
    root: Path,
    formats: Sequence[str] = FORMATS,
    *,
    reallogs: Path | None = None,
    synthetic: bool = True,
    say: Callable[[str], None] = print,
) -> dict[str, list[Base]]:
    """Build the bases of ``formats`` under ``root`` (an empty folder); format → bases.

    A format with no base (no writer and no real log found) maps to an empty list, with a line
    through ``say`` saying why.
    """
    root.mkdir(parents=True, exist_ok=True)
    found = _synthetic(root, formats) if synthetic else []
    real = reallogs_dir() if reallogs is None else reallogs
    if real.is_dir():
        found += _real(root, formats, real, say)
    else:
        say(f"bench_fuzz: {real} absent; real-log bases skipped")
    out: dict[str, list[Base]] = {fmt: [b for b in found if b.format == fmt] for fmt in formats}
    for fmt, bases in out.items():
        if not bases:
            say(f"bench_fuzz: no base log for {fmt}; format skipped")
    return out
