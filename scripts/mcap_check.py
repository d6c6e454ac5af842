#!/usr/bin/env python3
"""Third-party check of a pignav run.mcap with the Python `mcap` reader (PyPI).

Usage: scripts/mcap_check.py OUT/run.mcap [OUT [RUN]]
Lists every channel with its schema and message count, and checks them against the
result folder: one /forward/fix and /forward/state message per trajectory.csv row, one
/smoothed/* per smoothed.csv row, one /junctions per junctions.csv row, one /findings per
features.csv row, one /tally per tally.csv row, one /centreline. With the run folder RUN
also the raw inputs: one /imu per increment (imu.csv rows but the first, which only opens
the first interval), one /odometer per odometer.csv row, one /agm per agm.csv row; and
every /imu and /odometer message is decoded through the protobuf schema embedded in the
file (mcap-protobuf-support, PyPI), its t equal to the message's log time.
Exits 1 on any mismatch.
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


def decode_raw(mcap_path):
    """Decodes /imu and /odometer with the embedded schemas; returns the bad messages."""
    from mcap_protobuf.decoder import DecoderFactory

    bad = 0
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, _channel, message, proto in reader.iter_decoded_messages(topics=["/imu", "/odometer"]):
            if round(proto.t * 1e9) != message.log_time:
                bad += 1
            if _channel.topic == "/imu" and (len(proto.dtheta_rad) != 3 or len(proto.dv_mps) != 3):
                bad += 1
    return bad


def main():
    mcap_path = sys.argv[1]
    out = sys.argv[2] if len(sys.argv) > 2 else os.path.dirname(mcap_path)
    run = sys.argv[3] if len(sys.argv) > 3 else None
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
        "/tally": rows(os.path.join(out, "tally.csv")),
        "/centreline": 1,
    }
    if run:
        expected["/imu"] = rows(os.path.join(run, "imu.csv")) - 1
        expected["/odometer"] = rows(os.path.join(run, "odometer.csv"))
        expected["/agm"] = rows(os.path.join(run, "agm.csv"))
    bad = [(t, n, counts.get(t, 0)) for t, n in expected.items() if counts.get(t, 0) != n]
    for topic, want, got in bad:
        print(f"MISMATCH {topic}: expected {want}, file has {got}", file=sys.stderr)
    if schemas.get("/forward/fix", ("",))[0] != "foxglove.LocationFix":
        print("MISMATCH /forward/fix is not foxglove.LocationFix", file=sys.stderr)
        bad.append(("schema", 0, 0))
    if run:
        undecoded = decode_raw(mcap_path)
        if undecoded:
            print(f"MISMATCH {undecoded} raw messages whose decoded t or vectors are wrong", file=sys.stderr)
            bad.append(("decode", 0, undecoded))
    print(f"{sum(counts.values())} messages in {len(counts)} channels: {'ok' if not bad else 'FAILED'}")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
