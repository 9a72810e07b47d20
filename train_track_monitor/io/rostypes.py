"""The ROS 2 Jazzy definitions of the messages this package reads and writes, for rosbags.

``rosbags.typesys.get_typestore(Stores.ROS2_JAZZY)`` imports the definitions of
every ROS 2 distribution back to Dashing (~0.1 s of each start of a command or
node). ``messages.typestore`` registers only these types into an empty rosbags
store instead: the same definitions, so the same CDR bytes and message
definitions in a bag (test_bags checks them against rosbags' Jazzy store, and
``python -m train_track_monitor.io.rostypes`` prints them anew from it). A bag
with another type (``recover_bag`` of a foreign bag) gets rosbags' full store.
"""
from __future__ import annotations

from rosbags.interfaces import Nodetype

ROOTS = ("sensor_msgs/msg/PointCloud2", "sensor_msgs/msg/Imu", "nav_msgs/msg/Odometry",
         "diagnostic_msgs/msg/DiagnosticArray")

B, N, A, S = Nodetype.BASE, Nodetype.NAME, Nodetype.ARRAY, Nodetype.SEQUENCE
F64 = (B, ("float64", 0))
STR = (B, ("string", 0))

FIELDDEFS = {
    'builtin_interfaces/msg/Time': (
        [],
        [('sec', (B, ('int32', 0))), ('nanosec', (B, ('uint32', 0)))]),
    'diagnostic_msgs/msg/DiagnosticArray': (
        [],
        [('header', (N, 'std_msgs/msg/Header')), ('status', (S, ((N, 'diagnostic_msgs/msg/DiagnosticStatus'), 0)))]),
    'diagnostic_msgs/msg/DiagnosticStatus': (
        [('OK', 'byte', 0), ('WARN', 'byte', 1), ('ERROR', 'byte', 2), ('STALE', 'byte', 3)],
        [('level', (B, ('byte', 0))), ('name', STR), ('message', STR), ('hardware_id', STR),
         ('values', (S, ((N, 'diagnostic_msgs/msg/KeyValue'), 0)))]),
    'diagnostic_msgs/msg/KeyValue': (
        [],
        [('key', STR), ('value', STR)]),
    'geometry_msgs/msg/Point': (
        [],
        [('x', F64), ('y', F64), ('z', F64)]),
    'geometry_msgs/msg/Pose': (
        [],
        [('position', (N, 'geometry_msgs/msg/Point')), ('orientation', (N, 'geometry_msgs/msg/Quaternion'))]),
    'geometry_msgs/msg/PoseWithCovariance': (
        [],
        [('pose', (N, 'geometry_msgs/msg/Pose')), ('covariance', (A, (F64, 36)))]),
    'geometry_msgs/msg/Quaternion': (
        [],
        [('x', F64), ('y', F64), ('z', F64), ('w', F64)]),
    'geometry_msgs/msg/Twist': (
        [],
        [('linear', (N, 'geometry_msgs/msg/Vector3')), ('angular', (N, 'geometry_msgs/msg/Vector3'))]),
    'geometry_msgs/msg/TwistWithCovariance': (
        [],
        [('twist', (N, 'geometry_msgs/msg/Twist')), ('covariance', (A, (F64, 36)))]),
    'geometry_msgs/msg/Vector3': (
        [],
        [('x', F64), ('y', F64), ('z', F64)]),
    'nav_msgs/msg/Odometry': (
        [],
        [('header', (N, 'std_msgs/msg/Header')), ('child_frame_id', STR),
         ('pose', (N, 'geometry_msgs/msg/PoseWithCovariance')),
         ('twist', (N, 'geometry_msgs/msg/TwistWithCovariance'))]),
    'sensor_msgs/msg/Imu': (
        [],
        [('header', (N, 'std_msgs/msg/Header')), ('orientation', (N, 'geometry_msgs/msg/Quaternion')),
         ('orientation_covariance', (A, (F64, 9))), ('angular_velocity', (N, 'geometry_msgs/msg/Vector3')),
         ('angular_velocity_covariance', (A, (F64, 9))), ('linear_acceleration', (N, 'geometry_msgs/msg/Vector3')),
         ('linear_acceleration_covariance', (A, (F64, 9)))]),
    'sensor_msgs/msg/PointCloud2': (
        [],
        [('header', (N, 'std_msgs/msg/Header')), ('height', (B, ('uint32', 0))), ('width', (B, ('uint32', 0))),
         ('fields', (S, ((N, 'sensor_msgs/msg/PointField'), 0))), ('is_bigendian', (B, ('bool', 0))),
         ('point_step', (B, ('uint32', 0))), ('row_step', (B, ('uint32', 0))),
         ('data', (S, ((B, ('uint8', 0)), 0))), ('is_dense', (B, ('bool', 0)))]),
    'sensor_msgs/msg/PointField': (
        [('INT8', 'uint8', 1), ('UINT8', 'uint8', 2), ('INT16', 'uint8', 3), ('UINT16', 'uint8', 4),
         ('INT32', 'uint8', 5), ('UINT32', 'uint8', 6), ('FLOAT32', 'uint8', 7), ('FLOAT64', 'uint8', 8)],
        [('name', STR), ('offset', (B, ('uint32', 0))), ('datatype', (B, ('uint8', 0))),
         ('count', (B, ('uint32', 0)))]),
    'std_msgs/msg/Header': (
        [],
        [('stamp', (N, 'builtin_interfaces/msg/Time')), ('frame_id', STR)]),
}


def from_rosbags() -> dict:
    """ROOTS and every type they use, from rosbags' own Jazzy store (what FIELDDEFS must equal)."""
    from rosbags.typesys.stores import ros2_jazzy
    full, out = ros2_jazzy.FIELDDEFS, {}

    def walk(name: str) -> None:
        if name not in out:
            out[name] = full[name]
            for _, desc in full[name][1]:
                use(desc)

    def use(desc) -> None:
        if desc[0] == Nodetype.NAME:
            walk(desc[1])
        elif desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            use(desc[1][0])

    for root in ROOTS:
        walk(root)
    return out


if __name__ == "__main__":
    import pprint
    pprint.pprint(from_rosbags(), width=120)
