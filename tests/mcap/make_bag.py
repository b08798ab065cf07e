"""Writes a ROS 2 bag (MCAP, CDR) the way rosbag2 would, with mcap-ros2-support (not with this
project's code), for tests/mcap_import.rs.

    make_bag.py OUT.mcap VARIANT

Two seconds of a demonstration, from T0 (s since the epoch) on the message stamps:
* /camera/color/image_raw/compressed  sensor_msgs/msg/CompressedImage, PNG, 30 Hz;
* /camera/color/image_raw             sensor_msgs/msg/Image, rgb8, the same frames, 30 Hz;
* /franka/ee_pose                     geometry_msgs/msg/PoseStamped, 100 Hz;
* /joint_states                       sensor_msgs/msg/JointState, 50 Hz: seven arm joints and
                                      the hand's two fingers.
Frame i (at T0 + i/30 s) is 64×48 pixels of value i*3 % 256 in red, 255 - i in green, and
a diagonal band that moves with i. The pose at s seconds after T0 is x = 0.4 + 0.05 s,
y = -0.1, z = 0.3 + 0.02 s, rotated by 0.5 s rad about z; each finger is at 0.04 m before
1 s and 0.01 m after. Every message is logged 7 ms after its stamp.

VARIANT: `good`; `out-of-order` (two pose stamps swapped); `no-gripper` (no /joint_states);
`foxglove`: the same demonstration as a Foxglove recording instead (protobuf, written with
`mcap-protobuf-support` and `foxglove-schemas-protobuf`): /camera foxglove.RawImage (rgb8),
/ee_pose foxglove.PoseInFrame, /hand foxglove.JointStates.
"""

import io
import math
import sys

from mcap_ros2.writer import Writer
from PIL import Image

T0 = 1_700_000_000
DURATION_S = 2.0

TIME = """
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""

COMPRESSED = "std_msgs/Header header\nstring format\nuint8[] data" + TIME
RAW = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
    "uint8 is_bigendian\nuint32 step\nuint8[] data" + TIME
)
POSE = (
    "std_msgs/Header header\ngeometry_msgs/Pose pose" + TIME + """
================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
"""
)
JOINTS = (
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
    "float64[] effort" + TIME
)


def header(ns, frame):
    return {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": frame}


def frame_pixels(i):
    img = Image.new("RGB", (64, 48))
    px = img.load()
    for y in range(48):
        for x in range(64):
            band = 200 if (x + y + i) % 16 < 4 else 0
            px[x, y] = (i * 3 % 256, 255 - i, band)
    return img


def ticks(rate):
    n = int(DURATION_S * rate) + 1
    return [T0 * 1_000_000_000 + round(k * 1e9 / rate) for k in range(n)]


def pose_at(ns):
    s = (ns - T0 * 1_000_000_000) / 1e9
    yaw = 0.5 * s
    return {
        "position": {"x": 0.4 + 0.05 * s, "y": -0.1, "z": 0.3 + 0.02 * s},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
    }


def foxglove(out):
    from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer as ProtobufWriter

    def stamp(ns):
        return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)

    messages = []
    for i, ns in enumerate(ticks(30)):
        img = frame_pixels(i)
        messages.append((ns, "/camera", RawImage(
            timestamp=stamp(ns), frame_id="camera", width=64, height=48, encoding="rgb8",
            step=64 * 3, data=img.tobytes())))
    for ns in ticks(100):
        p = pose_at(ns)
        msg = PoseInFrame(timestamp=stamp(ns), frame_id="fr3_link0")
        for k in "xyz":
            setattr(msg.pose.position, k, p["position"][k])
        for k in "xyzw":
            setattr(msg.pose.orientation, k, p["orientation"][k])
        messages.append((ns, "/ee_pose", msg))
    for ns in ticks(50):
        finger = 0.04 if ns < (T0 + 1) * 1_000_000_000 else 0.01
        msg = JointStates(timestamp=stamp(ns))
        for name in ["fr3_finger_joint1", "fr3_finger_joint2"]:
            j = msg.joints.add()
            j.name, j.position = name, finger
        messages.append((ns, "/hand", msg))
    with open(out, "wb") as f:
        w = ProtobufWriter(f)
        for ns, topic, msg in sorted(messages, key=lambda m: m[0]):
            w.write_message(topic, msg, log_time=ns + 7_000_000, publish_time=ns + 7_000_000)
        w.finish()


def main():
    out, variant = sys.argv[1], sys.argv[2]
    if variant == "foxglove":
        foxglove(out)
        return
    messages = []  # (arrival ns, topic, schema, message)
    with open(out, "wb") as f:
        w = Writer(f)
        compressed = w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED)
        raw = w.register_msgdef("sensor_msgs/msg/Image", RAW)
        pose = w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE)
        joints = w.register_msgdef("sensor_msgs/msg/JointState", JOINTS)
        for i, ns in enumerate(ticks(30)):
            img = frame_pixels(i)
            png = io.BytesIO()
            img.save(png, format="PNG")
            h = header(ns, "camera_color_optical_frame")
            messages.append((ns, "/camera/color/image_raw/compressed", compressed,
                             {"header": h, "format": "png", "data": png.getvalue()}))
            messages.append((ns, "/camera/color/image_raw", raw,
                             {"header": h, "height": 48, "width": 64, "encoding": "rgb8",
                              "is_bigendian": 0, "step": 64 * 3, "data": img.tobytes()}))
        arrivals = ticks(100)
        stamps = list(arrivals)
        if variant == "out-of-order":
            stamps[50], stamps[51] = stamps[51], stamps[50]
        for arrival, ns in zip(arrivals, stamps):
            messages.append((arrival, "/franka/ee_pose", pose,
                             {"header": header(ns, "fr3_link0"), "pose": pose_at(ns)}))
        if variant != "no-gripper":
            for ns in ticks(50):
                finger = 0.04 if ns < (T0 + 1) * 1_000_000_000 else 0.01
                names = [f"fr3_joint{j}" for j in range(1, 8)] + ["fr3_finger_joint1", "fr3_finger_joint2"]
                messages.append((ns, "/joint_states", joints,
                                 {"header": header(ns, ""), "name": names,
                                  "position": [0.1 * j for j in range(7)] + [finger, finger],
                                  "velocity": [], "effort": []}))
        # Logged in arrival order (an out-of-order stamp arrives in its neighbour's slot).
        for k in sorted(range(len(messages)), key=lambda k: (messages[k][0], k)):
            ns, topic, schema, msg = messages[k]
            log = ns + 7_000_000
            w.write_message(topic, schema, msg, log_time=log, publish_time=log)
        w.finish()


if __name__ == "__main__":
    main()
