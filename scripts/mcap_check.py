#!/usr/bin/env python3
"""Third-party check of a pignav run.mcap with the Python `mcap` reader (PyPI).

Usage: scripts/mcap_check.py OUT/run.mcap [OUT]
Lists every channel with its schema and message count, and checks them against the
result folder: one /forward/fix and /forward/state message per trajectory.csv row, one
/smoothed/* per smoothed.csv row, one /junctions per junctions.csv row, one /findings per
features.csv row, one /centreline. Exits 1 on any mismatch.
"""
import collections
import os
import sys

from mcap.reader import make_reader


def rows(path):
    if not os.path.exists(path):
        return 0
    with open(path) as f:
        return sum(1 for line in f if line.strip() and not line.startswith("#")) - 1


def main():
    mcap_path = sys.argv[1]
    out = sys.argv[2] if len(sys.argv) > 2 else os.path.dirname(mcap_path)
    counts = collections.Counter()
    schemas = {}
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, _message in reader.iter_messages():
            counts[channel.topic] += 1
            schemas[channel.topic] = (schema.name if schema else "-", channel.message_encoding)
    for topic in sorted(counts):
        name, enc = schemas[topic]
        print(f"{topic:24} {name:26} {enc:9} {counts[topic]}")
    expected = {
        "/forward/fix": rows(os.path.join(out, "trajectory.csv")),
        "/forward/state": rows(os.path.join(out, "trajectory.csv")),
        "/smoothed/fix": rows(os.path.join(out, "smoothed.csv")),
        "/smoothed/state": rows(os.path.join(out, "smoothed.csv")),
        "/junctions": rows(os.path.join(out, "junctions.csv")),
        "/findings": rows(os.path.join(out, "features.csv")),
        "/centreline": 1,
    }
    bad = [(t, n, counts.get(t, 0)) for t, n in expected.items() if counts.get(t, 0) != n]
    for topic, want, got in bad:
        print(f"MISMATCH {topic}: expected {want}, file has {got}", file=sys.stderr)
    if schemas.get("/forward/fix", ("",))[0] != "foxglove.LocationFix":
        print("MISMATCH /forward/fix is not foxglove.LocationFix", file=sys.stderr)
        bad.append(("schema", 0, 0))
    print(f"{sum(counts.values())} messages in {len(counts)} channels: {'ok' if not bad else 'FAILED'}")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
