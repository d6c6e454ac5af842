#!/usr/bin/env python3
"""Writes the udp_frame seeds under fuzz/corpus/udp_frame/: one valid frame of every kind
(layout: stages/ingest/src/udp.rs), malformed variants (names start `bad_`: each is refused
by parse_frame, checked by tests/seeds.rs), and a few datagram sequences (`seq_`) for the
LiveMerge half of the target. Deterministic; run by gen_corpus.sh."""
import os
import struct
import sys

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus", "udp_frame")


def frame(kind, seq, payload, version=1, magic=b"PGNV", declared=None):
    n = len(payload) if declared is None else declared
    return magic + bytes([version, kind]) + struct.pack("<HQ", n, seq) + payload


def imu(seq, t, g, a, form):
    return frame(1, seq, struct.pack("<7d", t, *g, *a) + bytes([form]))


def odometer(seq, t, d):
    return frame(2, seq, struct.pack("<dB", t, len(d)) + struct.pack(f"<{len(d)}d", *d))


def agm(seq, t, ident, lat=45.0, lon=-75.0, h=80.0):
    raw = ident.encode() if isinstance(ident, str) else ident
    return frame(3, seq, struct.pack("<4dB", t, lat, lon, h, len(raw)) + raw)


def end(imu_n, odo_n, agm_n):
    return frame(4, 0, struct.pack("<3Q", imu_n, odo_n, agm_n))


def seeds():
    g, a = (1e-3, -2e-3, 0.5), (0.1, -0.2, -9.81)
    nan = float("nan")
    yield "imu_rates", imu(0, 12.0025, g, a, 0)
    yield "imu_increments", imu(7, 12.0025, (2.5e-6, 0.0, -1e-7), (2.5e-4, 0.0, -0.0245), 1)
    yield "odometer_1", odometer(0, 3.25, [100.0 / 3.0])
    yield "odometer_3", odometer(1, 3.5, [1.0, 1.01, 0.99])
    yield "odometer_8", odometer(2**64 - 2, 3.75, [float(i) for i in range(8)])
    yield "agm_short", agm(0, 600.5, "A")
    yield "agm_utf8_32", agm(2, 601.0, "AGM-17 Ω north bank 0123456789X")  # 32 bytes
    yield "end_of_run", end(240_001, 60_000, 3)
    ok = imu(0, 1.0, g, a, 0)
    yield "bad_short", ok[:15]
    yield "bad_magic", b"XGNV" + ok[4:]
    yield "bad_version", ok[:4] + b"\x02" + ok[5:]
    yield "bad_type", ok[:5] + b"\x05" + ok[6:]
    yield "bad_length_mismatch", ok[:-1]
    yield "bad_imu_payload", frame(1, 0, ok[16:-8])
    yield "bad_imu_nan", imu(0, 1.0, (0.0, nan, 0.0), a, 0)
    yield "bad_imu_form", imu(0, 1.0, g, a, 2)
    yield "bad_wheels_0", frame(2, 0, struct.pack("<dB", 1.0, 0) + struct.pack("<d", 0.0))
    yield "bad_wheels_9", frame(2, 0, struct.pack("<dB", 1.0, 9) + struct.pack("<9d", *[0.0] * 9))
    yield "bad_odometer_inf", odometer(0, 1.0, [0.0, float("inf")])
    yield "bad_agm_id_0", frame(3, 0, struct.pack("<4dB", 1.0, 45.0, -75.0, 80.0, 0))
    yield "bad_agm_id_33", agm(0, 1.0, "x" * 33)
    yield "bad_agm_not_utf8", agm(0, 1.0, b"A\xff")
    yield "bad_agm_control", agm(0, 1.0, "A\nB")
    yield "bad_end_short", frame(4, 0, struct.pack("<2Q", 1, 2))
    # Sequences for LiveMerge (one datagram per PGNV): a clean little run, then one with
    # a gap, a repeat, time going back, a form change and a wheel-count change.
    clean = [imu(0, 0.0, (0, 0, 0), (0, 0, 0), 1)]
    for i in range(1, 5):
        clean.append(imu(i, i * 0.0025, (1e-6, 0, 0), (0, 0, -0.0245), 1))
    clean += [odometer(0, 0.005, [0.1, 0.1]), agm(0, 0.0075, "A1"), end(5, 1, 1)]
    yield "seq_clean_run", b"".join(clean)
    messy = [
        imu(0, 0.0, g, a, 0),
        imu(2, 0.01, g, a, 0),
        imu(2, 0.02, g, a, 0),
        imu(3, 0.005, g, a, 0),
        imu(4, 0.03, g, a, 1),
        odometer(0, 0.01, [0.1]),
        odometer(1, 0.02, [0.2, 0.2]),
        b"garbage",
        end(9, 3, 0),
    ]
    yield "seq_messy_run", b"".join(messy)


def main():
    os.makedirs(OUT, exist_ok=True)
    n = 0
    for name, data in seeds():
        with open(os.path.join(OUT, name), "wb") as f:
            f.write(data)
        n += 1
    print(f"udp_frame: {n} seeds", file=sys.stderr)


if __name__ == "__main__":
    main()
