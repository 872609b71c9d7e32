#!/usr/bin/env python3
"""Independent check of `mm-export --to ros2` (used by tests/export.rs).

    check_ros2.py FILE.mcap BAG_DIR [START_S END_S]

Reads BAG_DIR with `rosbags` (its own rosbag2 and CDR implementation) and deserializes every
message; reads FILE.mcap with the official `mcap` package and decodes it with
`mcap-protobuf-support`. Then checks:

* the bag's type definitions (the `ros2msg` schemas in its MCAP file) parse, and define the
  same fields as rosbags' own ROS 2 Humble types;
* `/joint_states`, `/tool/pose`, `/platform/pose` hold one message per plant sample of
  `/plant/state` (in the window, when given), `/tool/desired_pose` one per `/reference` sample,
  `/tf` one per `/tf` message, each stamped with the sample's run time and every value equal
  bit for bit (positions, velocities, efforts, the tool's and the platform's poses, every
  transform), the heading's yaw quaternion, which both sides compute, within one ULP;
* `metadata.yaml`'s counts and times are the messages'.

Prints `checked N values in M messages`; exits 1 with the first difference otherwise.
"""
import math
import struct
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

mcap_path, bag_dir = sys.argv[1], Path(sys.argv[2])
window = (float(sys.argv[3]), float(sys.argv[4])) if len(sys.argv) > 4 else None
checked = 0


def fail(why):
    raise SystemExit(f"check_ros2: {why}")


def same(a, b, where, ulps=0):
    global checked
    checked += 1
    if math.isnan(a) and math.isnan(b):
        return
    if struct.pack("<d", a) != struct.pack("<d", b):
        if ulps and abs(struct.unpack("<q", struct.pack("<d", a))[0] - struct.unpack("<q", struct.pack("<d", b))[0]) <= ulps:
            return
        fail(f"{where}: bag {a!r} != recording {b!r}")


# The recording, independently.
epoch = None
period = None
expected = {"/joint_states": [], "/tool/pose": [], "/platform/pose": [], "/tool/desired_pose": [], "/tf": []}
with open(mcap_path, "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for _schema, channel, message, m in reader.iter_decoded_messages(topics=["/run", "/plant/state", "/reference", "/tf"]):
        if channel.topic == "/run":
            continue
        if channel.topic == "/tf":
            expected["/tf"].append((message.log_time, m))
            continue
        for k in range(m.steps):
            n = m.first_step + k
            expected_row = (n, k, m)
            if channel.topic == "/plant/state":
                for topic in ("/joint_states", "/tool/pose", "/platform/pose"):
                    expected[topic].append(expected_row)
            else:
                expected["/tool/desired_pose"].append(expected_row)

# The run's epoch and arm period, from the /run header the recording starts with.
with open(mcap_path, "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for _schema, _channel, message, m in reader.iter_decoded_messages(topics=["/run"]):
        epoch = message.log_time
        period = m.arm_period_nanos
        break
if epoch is None or not period:
    fail("no /run header with the arm period")


def in_window(t_nanos):
    if window is None:
        return True
    return window[0] * 1e9 <= t_nanos <= window[1] * 1e9


for topic in ("/joint_states", "/tool/pose", "/platform/pose", "/tool/desired_pose"):
    expected[topic] = [r for r in expected[topic] if in_window(r[0] * period)]
expected["/tf"] = [r for r in expected["/tf"] if in_window(r[0] - epoch)]

# The bag's own definitions against rosbags' ROS 2 types.
humble = get_typestore(Stores.ROS2_HUMBLE)
with open(next(bag_dir.glob("*.mcap")), "rb") as f:
    summary = make_reader(f).get_summary()
for schema in summary.schemas.values():
    if schema.encoding != "ros2msg":
        fail(f"schema {schema.name}: encoding {schema.encoding}")
    parsed = get_types_from_msg(schema.data.decode(), schema.name)
    for name, (_consts, fields) in parsed.items():
        theirs = humble.fielddefs[name][1]
        if [f[0] for f in fields] != [f[0] for f in theirs]:
            fail(f"{name}: fields {[f[0] for f in fields]} vs ROS 2's {[f[0] for f in theirs]}")
for channel in summary.channels.values():
    if channel.message_encoding != "cdr":
        fail(f"{channel.topic}: encoding {channel.message_encoding}")

got = {t: [] for t in expected}
with AnyReader([bag_dir], default_typestore=humble) as bag:
    for connection, t, raw in bag.messages():
        got[connection.topic].append((t, bag.deserialize(raw, connection.msgtype)))
    counts = {c.topic: c.msgcount for c in bag.connections}

for topic, rows in expected.items():
    if len(got[topic]) != len(rows):
        fail(f"{topic}: {len(got[topic])} messages, the recording has {len(rows)}")
    if counts.get(topic) != len(rows):
        fail(f"{topic}: metadata.yaml counts {counts.get(topic)}, not {len(rows)}")

for topic in ("/joint_states", "/tool/pose", "/platform/pose", "/tool/desired_pose"):
    for (t, msg), (n, k, m) in zip(got[topic], expected[topic]):
        stamp = epoch + n * period
        where = f"{topic} sample {n}"
        if t != stamp or msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec != stamp:
            fail(f"{where}: stamped {t}, not {stamp}")
        if topic == "/joint_states":
            if list(msg.name) != ["joint_1", "joint_2", "joint_3", "wheel_right", "wheel_left"]:
                fail(f"{where}: names {msg.name}")
            want = [
                (msg.position, list(m.q_rad[3 * k:3 * k + 3]) + [m.wheel_right_rad[k], m.wheel_left_rad[k]]),
                (msg.velocity, list(m.qd_rad_per_s[3 * k:3 * k + 3]) + [m.wheel_right_rad_per_s[k], m.wheel_left_rad_per_s[k]]),
                (msg.effort, list(m.applied_torque_nm[3 * k:3 * k + 3]) + [math.nan, math.nan]),
            ]
            for values, wanted in want:
                for a, b in zip(values, wanted, strict=True):
                    same(float(a), b, where)
            continue
        if msg.header.frame_id != "world":
            fail(f"{where}: frame {msg.header.frame_id}")
        p, q = msg.pose.position, msg.pose.orientation
        if topic == "/platform/pose":
            h = m.heading_rad[k]
            position, orientation = (m.x_o_m[k], m.y_o_m[k], 0.0), (0.0, 0.0, math.sin(h / 2), math.cos(h / 2))
        else:
            tool = m.tool_m if topic == "/tool/pose" else m.desired_tool_m
            position, orientation = tuple(tool[3 * k:3 * k + 3]), (0.0, 0.0, 0.0, 1.0)
        for a, b in zip((p.x, p.y, p.z), position):
            same(a, b, where)
        # The heading's quaternion is computed (mm's pure-Rust libm against this Python's
        # platform libm): within one ULP; the recorded values above are exact.
        for a, b in zip((q.x, q.y, q.z, q.w), orientation):
            same(a, b, where, ulps=1)

for (t, msg), (log_time, m) in zip(got["/tf"], expected["/tf"]):
    if t != log_time or len(msg.transforms) != len(m.transforms):
        fail(f"/tf at {log_time}: at {t} with {len(msg.transforms)} transforms")
    for a, b in zip(msg.transforms, m.transforms):
        where = f"/tf at {log_time} {b.child_frame_id}"
        if (a.header.frame_id, a.child_frame_id) != (b.parent_frame_id, b.child_frame_id):
            fail(f"{where}: frames {a.header.frame_id} -> {a.child_frame_id}")
        if a.header.stamp.sec != b.timestamp.seconds or a.header.stamp.nanosec != b.timestamp.nanos:
            fail(f"{where}: stamp")
        tr, ro = a.transform.translation, a.transform.rotation
        for x, y in zip((tr.x, tr.y, tr.z, ro.x, ro.y, ro.z, ro.w),
                        (b.translation.x, b.translation.y, b.translation.z, b.rotation.x, b.rotation.y, b.rotation.z, b.rotation.w)):
            same(x, y, where)

# metadata.yaml's times, as rosbag2's reader gives them.
with Reader(bag_dir) as r:
    stamps = [t for rows in got.values() for t, _ in rows]
    if stamps and (r.start_time != min(stamps) or r.end_time != max(stamps) + 1):
        fail(f"metadata.yaml times {r.start_time}..{r.end_time}, messages {min(stamps)}..{max(stamps)}")

print(f"checked {checked} values in {sum(len(v) for v in got.values())} messages")
