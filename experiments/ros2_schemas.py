"""ROS 2 message definitions of the recording's channels (ros2msg text, CDR on the wire).

Standard types (sensor_msgs/Imu, sensor_msgs/MagneticField,
sensor_msgs/JointState, geometry_msgs/PoseArray) carry the data; four small
``tdcr_msgs`` wrappers group one record's messages so that a record is one
MCAP message. Foxglove, PlotJuggler and ``ros2 bag`` read them from the
definitions embedded in the file. Field lists follow the published ROS 2
interface definitions.
"""

from __future__ import annotations

SEP = "=" * 80

_DEFS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "geometry_msgs/PoseArray": "std_msgs/Header header\ngeometry_msgs/Pose[] poses\n",
    "sensor_msgs/Imu": (
        "std_msgs/Header header\n"
        "geometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
        "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
        "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n"
    ),
    "sensor_msgs/MagneticField": (
        "std_msgs/Header header\ngeometry_msgs/Vector3 magnetic_field\nfloat64[9] magnetic_field_covariance\n"
    ),
    "sensor_msgs/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    ),
    "tdcr_msgs/AttitudeFrame": (
        "# one sweep of 96-byte blocks; header.stamp = the last block's stamp\n"
        "std_msgs/Header header\n"
        "# one per board (0 = base); header.stamp = that block's stamp, frame_id = board_<b>\n"
        "sensor_msgs/Imu[] imu\n"
        "# each board's latest magnetometer conversion at its block read (coil off), raw\n"
        "sensor_msgs/MagneticField[] mag\n"
    ),
    "tdcr_msgs/MagRound": (
        "# one round of 12-byte magnetometer blocks during a coil burst\n"
        "std_msgs/Header header\n"
        "int32 coil  # board whose coil is on, -1 for none\n"
        "sensor_msgs/MagneticField[] mag  # frame_id = board_<b> of each receiver, raw\n"
    ),
    "tdcr_msgs/SpoolState": (
        "# tendon servos: state.position rad (4096 ticks/turn), state.velocity rad/s\n"
        "sensor_msgs/JointState state\n"
        "float64[] goal_velocity  # rad/s, the command\n"
        "bool[] torque_enabled\n"
        "float64[] present_current  # A, the Present Current register (2.69 mA units)\n"
    ),
    "tdcr_msgs/GroundTruth": (
        "# simulation only: poses[i].position = pivot p_i (world, m), orientation = body i\n"
        "geometry_msgs/PoseArray bodies\n"
        "float64[] tendon_tension  # N\n"
    ),
}

_DEPS = {
    "std_msgs/Header": ["builtin_interfaces/Time"],
    "geometry_msgs/Pose": ["geometry_msgs/Point", "geometry_msgs/Quaternion"],
    "geometry_msgs/PoseArray": ["std_msgs/Header", "geometry_msgs/Pose"],
    "sensor_msgs/Imu": ["std_msgs/Header", "geometry_msgs/Quaternion", "geometry_msgs/Vector3"],
    "sensor_msgs/MagneticField": ["std_msgs/Header", "geometry_msgs/Vector3"],
    "sensor_msgs/JointState": ["std_msgs/Header"],
    "tdcr_msgs/AttitudeFrame": ["std_msgs/Header", "sensor_msgs/Imu", "sensor_msgs/MagneticField"],
    "tdcr_msgs/MagRound": ["std_msgs/Header", "sensor_msgs/MagneticField"],
    "tdcr_msgs/SpoolState": ["sensor_msgs/JointState"],
    "tdcr_msgs/GroundTruth": ["geometry_msgs/PoseArray"],
}


def _closure(name: str, seen: list[str]) -> None:
    for dep in _DEPS.get(name, []):
        if dep not in seen:
            seen.append(dep)
            _closure(dep, seen)


def msgdef(name: str) -> tuple[str, str]:
    """(datatype, full definition text with its dependencies) as MCAP's ros2msg encoding wants."""
    deps: list[str] = []
    _closure(name, deps)
    parts = [_DEFS[name]] + [f"{SEP}\nMSG: {d}\n{_DEFS[d]}" for d in deps]
    pkg, typ = name.split("/")
    return f"{pkg}/msg/{typ}", "".join(parts)
