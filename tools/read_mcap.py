#!/usr/bin/env python3
"""Independent reader of mm recordings (used by tests/python_reader.rs).

Reads FILE.mcap with the official `mcap` package, decodes every message of every channel
with `mcap-protobuf-support` from the schemas embedded in the file (no generated code), and
checks the counts against the file's own statistics. Prints one line per channel,
`TOPIC SCHEMA COUNT`, then `total N`, and a few decoded values for cross-checks. Exits 1 on
any mismatch or undecodable message.
"""
import sys
from collections import Counter

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main() -> int:
    path = sys.argv[1]
    counts = Counter()
    schema_of = {}
    plant_steps = 0
    arm_steps = 0
    last_tool = None
    last_best = None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            schema_of[channel.topic] = schema.name
            if schema.name == "mm.v1.PlantState":
                plant_steps += decoded.steps
                last_tool = list(decoded.tool_m[-3:])
            elif schema.name == "mm.v1.EvolutionGeneration":
                last_best = decoded.best_fitness
            elif schema.name == "mm.v1.PrecompensatorInput":
                arm_steps += decoded.steps
                if len(decoded.desired_rad) != 3 * decoded.steps:
                    print(f"bad block at step {decoded.first_step}", file=sys.stderr)
                    return 1
    stats = summary.statistics
    ok = True
    for channel_id, expected in stats.channel_message_counts.items():
        topic = summary.channels[channel_id].topic
        if counts[topic] != expected:
            print(f"{topic}: decoded {counts[topic]}, statistics say {expected}", file=sys.stderr)
            ok = False
    total = sum(counts.values())
    if total != stats.message_count:
        print(f"decoded {total} messages, statistics say {stats.message_count}", file=sys.stderr)
        ok = False
    for topic in sorted(counts):
        print(f"{topic} {schema_of[topic]} {counts[topic]}")
    print(f"total {total}")
    print(f"plant_steps {plant_steps}")
    print(f"arm_steps {arm_steps}")
    if last_tool is not None:
        print("last_tool " + " ".join(repr(v) for v in last_tool))
    if last_best is not None:
        print(f"last_best {last_best!r}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
