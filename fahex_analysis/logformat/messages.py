"""ROS 2 message definitions (``ros2msg`` text) of every type the lab's logs use.

The texts are what ``ros2 bag record`` embeds in MCAP schemas (comments trimmed); the lab's own
``fahex_msgs`` are exactly as in ``docs/logs.md#messages``. ``schema_text`` builds the "schema with
dependencies" (the main definition, then each dependency after a ``====`` line and a
``MSG: pkg/Name`` line), and ``parse_schema`` reads such a text back into rosbags field
definitions, which is how readers get types from the *embedded* schema rather than from these
copies.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

# Type names use the ROS 2 long form ``pkg/msg/Name`` everywhere in this project.
MSG_DEFINITIONS: dict[str, str] = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/msg/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/msg/PoseStamped": "std_msgs/Header header\nPose pose\n",
    "geometry_msgs/msg/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/msg/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    ),
    "geometry_msgs/msg/Twist": "Vector3 linear\nVector3 angular\n",
    "geometry_msgs/msg/Wrench": "Vector3 force\nVector3 torque\n",
    "geometry_msgs/msg/WrenchStamped": "std_msgs/Header header\nWrench wrench\n",
    "geometry_msgs/msg/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/msg/TwistWithCovariance": "Twist twist\nfloat64[36] covariance\n",
    "sensor_msgs/msg/Imu": (
        "std_msgs/Header header\n"
        "geometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance # Row major about x, y, z axes\n"
        "geometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance # Row major about x, y, z axes\n"
        "geometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance # Row major x, y z\n"
    ),
    "nav_msgs/msg/Odometry": (
        "std_msgs/Header header\n"
        "string child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n"
    ),
    "fahex_msgs/msg/EscTelemetry": (
        "std_msgs/Header header\n"
        "float32[6] rpm          # measured mechanical rotor speed, index = rotor number - 1\n"
        "float32[6] voltage\n"
        "float32[6] current\n"
        "float32[6] temperature\n"
    ),
    "fahex_msgs/msg/ControllerState": (
        "std_msgs/Header header  # stamp = controller tick\n"
        'string controller       # "geo" or "indi"\n'
        "float64 rate_hz\n"
        "float64[3] p_ref\n"
        "float64[3] v_ref\n"
        "float64[3] a_ref\n"
        "float64[4] q_ref        # w, x, y, z\n"
        "float64[3] w_ref\n"
        "float64[3] dw_ref\n"
        "float64[6] nu           # pseudo-controls [nu_p; nu_att]\n"
        "float64[6] u            # unclipped rotor input w|w|\n"
        "float64[6] w_cmd        # commanded rotor speed after limits, rad/s\n"
        "bool saturated\n"
        "float64[6] injected_noise   # experiment 5: [accel xyz, gyro xyz] added to feedback\n"
        "float64[6] y_dot0       # INDI only: filtered [p_ddot_0; w_dot_0]; zeros for GEO\n"
        "float64[6] u0           # INDI only: filtered measured input; zeros for GEO\n"
    ),
    "fahex_msgs/msg/Event": (
        "std_msgs/Header header\n"
        "string name             # experiment_start, experiment_end, step, load_on, load_off, "
        "gust_on, gust_off\n"
        "string detail\n"
    ),
}

# Table name -> (default topic, message type) of the lab's recorder and the simulator
# (docs/logs.md#topics).
DEFAULT_TOPICS: dict[str, tuple[str, str]] = {
    "pose": ("/vrpn_mocap/fahex/pose", "geometry_msgs/msg/PoseStamped"),
    "imu": ("/fahex/imu", "sensor_msgs/msg/Imu"),
    "esc": ("/fahex/esc", "fahex_msgs/msg/EscTelemetry"),
    "state": ("/fahex/odometry", "nav_msgs/msg/Odometry"),
    "setpoint": ("/fahex/setpoint", "geometry_msgs/msg/PoseStamped"),
    "controller": ("/fahex/controller", "fahex_msgs/msg/ControllerState"),
    "events": ("/fahex/events", "fahex_msgs/msg/Event"),
    "sim_state": ("/sim/state", "nav_msgs/msg/Odometry"),
    "sim_wrench": ("/sim/wrench", "geometry_msgs/msg/WrenchStamped"),
}

SEPARATOR = "=" * 80
_PRIMITIVES = frozenset(
    [
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
        "wstring",
    ]
)
_FIELD = re.compile(r"^\s*([A-Za-z0-9_/]+)(?:\[[^\]]*\])?\s+[A-Za-z0-9_]+")


def short_name(typename: str) -> str:
    """``pkg/msg/Name`` -> ``pkg/Name`` (the form used after ``MSG:`` and inside definitions)."""
    parts = typename.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) == 3 else typename


def long_name(typename: str, package: str) -> str:
    """A field type as written in a .msg (``Point``, ``std_msgs/Header``) -> ``pkg/msg/Name``."""
    parts = typename.split("/")
    if len(parts) == 1:
        return f"{package}/msg/{parts[0]}"
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return typename


def dependencies(typename: str) -> list[str]:
    """Complex field types ``typename`` uses, depth first, each once (long names)."""
    seen: list[str] = []

    def visit(name: str) -> None:
        package = name.split("/")[0]
        for line in MSG_DEFINITIONS[name].splitlines():
            match = _FIELD.match(line.split("#", 1)[0])
            if match is None or match[1] in _PRIMITIVES or "=" in line.split("#", 1)[0]:
                continue
            dep = long_name(match[1], package)
            if dep not in seen:
                seen.append(dep)
                visit(dep)

    visit(typename)
    return seen


def schema_text(typename: str) -> str:
    """The ros2msg schema with dependencies for ``typename``, as ``ros2 bag record`` embeds it."""
    parts = [MSG_DEFINITIONS[typename]]
    for dep in dependencies(typename):
        parts.append(f"{SEPARATOR}\nMSG: {short_name(dep)}\n{MSG_DEFINITIONS[dep]}")
    return "".join(parts)


@functools.lru_cache(maxsize=256)
def _types_of(text: str, typename: str) -> tuple[tuple[str, Any], ...]:
    return tuple(get_types_from_msg(text, typename).items())


def _types_from_msg(text: str, typename: str) -> dict[str, Any]:
    """``get_types_from_msg``, memoised: the schemas of one log repeat the same dependencies.

    rosbags' parser takes ~3 ms a definition; a log's nine schemas embed ~50 definitions of
    ~20 distinct types (Header, Time, Vector3, …). Each call gets its own copies of the
    (constants, fields) lists; their entries are tuples.
    """
    return {
        name: (list(consts), list(fields)) for name, (consts, fields) in _types_of(text, typename)
    }


def parse_schema(typename: str, text: str) -> dict[str, Any]:
    """rosbags field definitions of ``typename`` and its dependencies from a ros2msg schema text.

    The text is split at the ``====`` separator lines; each part after the first names its type
    on a ``MSG: pkg/Name`` line. Raises whatever rosbags raises on a malformed definition.
    """
    types: dict[str, Any] = {}
    blocks = re.split(r"^={10,}\s*$", text, flags=re.MULTILINE)
    types.update(_types_from_msg(blocks[0], typename))
    for block in blocks[1:]:
        body = block.lstrip("\n")
        first, _, rest = body.partition("\n")
        if not first.startswith("MSG:"):
            raise ValueError(f"schema part without a 'MSG: pkg/Name' line: {first[:60]!r}")
        name = first[4:].strip()
        types.update(_types_from_msg(rest, long_name(name, name.split("/")[0])))
    return types


def build_typestore(definitions: Mapping[str, str] | None = None) -> Any:
    """A rosbags typestore holding ``definitions`` (default: every type in ``MSG_DEFINITIONS``)."""
    store = get_typestore(Stores.EMPTY)
    types: dict[str, Any] = {}
    for name, text in (definitions or MSG_DEFINITIONS).items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store
