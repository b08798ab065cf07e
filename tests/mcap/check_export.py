"""Reads an MCAP file `seeswitch export mcap` wrote the way other tools read it, and checks
what tests/mcap_export.rs needs to hold:

- the official `mcap` reader decodes every message against the schema the file carries
  (`mcap-protobuf-support`), and Foxglove's own protobuf classes
  (`foxglove-schemas-protobuf`) decode every foxglove.* message;
- one clock: each Foxglove message's timestamp is its log time, and log times never go back
  in file order; the chunks are zstd;
- Rerun (`rerun mcap convert`, then `rerun rrd print`) shows the frames as images, the pose
  as poses, `/tf` as transforms and the logs as text logs, and no topic as raw blobs.

Usage: check_export.py FILE.mcap RERUN_BINARY. Prints one JSON line of what it found; exits
non-zero with the reason at the first check that fails.
"""

import json
import re
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

FOXGLOVE = {
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.PoseInFrame": PoseInFrame,
    "foxglove.FrameTransforms": FrameTransforms,
    "foxglove.JointStates": JointStates,
    "foxglove.Log": Log,
}


def fail(why: str) -> None:
    print(f"FAILED: {why}", file=sys.stderr)
    sys.exit(1)


def stamp_ns(message) -> int:
    stamp = message.transforms[0].timestamp if isinstance(message, FrameTransforms) else message.timestamp
    return stamp.seconds * 1_000_000_000 + stamp.nanos


def read(path: Path) -> dict:
    """Every message in file order, decoded twice (the file's schema, Foxglove's classes)."""
    per_topic, schemas = Counter(), {}
    last, first = 0, None
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        compressions = sorted({c.compression for c in summary.chunk_indexes})
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            if message.log_time < last:
                fail(f"{channel.topic} message {message.sequence} at {message.log_time} is before {last}")
            last, first = message.log_time, first or message.log_time
            per_topic[channel.topic] += 1
            schemas[channel.topic] = schema.name
            theirs = FOXGLOVE.get(schema.name)
            if theirs is None:
                continue
            ours = theirs.FromString(message.data)
            if stamp_ns(ours) != message.log_time:
                fail(f"{channel.topic}: stamped {stamp_ns(ours)}, logged at {message.log_time}: two clocks")
            if decoded.SerializeToString(deterministic=True) != ours.SerializeToString(deterministic=True):
                fail(f"{channel.topic}: the file's schema and Foxglove's read the message differently")
            if isinstance(ours, CompressedImage) and not (ours.format == "png" and ours.data[:4] == b"\x89PNG"):
                fail(f"{channel.topic}: an image that is not the PNG it says ({ours.format})")
    return {
        "per_topic": dict(per_topic),
        "schemas": schemas,
        "compressions": compressions,
        "span_s": (last - (first or last)) / 1e9,
    }


def rerun_columns(path: Path, rerun: str) -> dict:
    """What Rerun makes of the file: per topic, the component columns of `rerun rrd print`
    after `rerun mcap convert` (e.g. `EncodedImage:blob` where it shows an image)."""
    with tempfile.TemporaryDirectory() as d:
        rrd = Path(d) / "export.rrd"
        subprocess.run([rerun, "mcap", "convert", str(path), "-o", str(rrd)], check=True, capture_output=True)
        printed = subprocess.run([rerun, "rrd", "print", str(rrd)], check=True, capture_output=True, text=True)
    columns: dict = {}
    for line in printed.stdout.splitlines():
        match = re.search(r" - (/\S+) - data columns: \[(.*)\]", line)
        if match and not match.group(1).startswith("/__"):
            columns.setdefault(match.group(1), set()).update(match.group(2).split())
    return columns


# What Rerun must show each topic as (a column of its archetype), not a raw blob.
RERUN_SHOWS = {
    "/eye_in_hand/image": "EncodedImage:blob",
    "/robot/pose": "InstancePoses3D:translations",
    "/tf": "Transform3D:translation",
    "/seeswitch/decisions": "TextLog:text",
    "/seeswitch/session": "TextLog:text",
}


def main() -> None:
    path, rerun = Path(sys.argv[1]), sys.argv[2]
    found = read(path)
    if found["compressions"] != ["zstd"]:
        fail(f"chunks compressed {found['compressions']}, not zstd")
    columns = rerun_columns(path, rerun)
    for topic, column in RERUN_SHOWS.items():
        if column not in columns.get(topic, set()):
            fail(f"Rerun shows {topic} as {sorted(columns.get(topic, []))}, not {column}")
    raw = [t for t, c in columns.items() if any("raw" in x.lower() for x in c)]
    if raw:
        fail(f"Rerun reads {raw} as raw blobs")
    found["rerun"] = {t: sorted(c) for t, c in columns.items()}
    print(json.dumps(found))


if __name__ == "__main__":
    main()
