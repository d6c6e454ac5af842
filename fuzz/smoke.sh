#!/usr/bin/env bash
# CI smoke: one build of every target, then each target for SMOKE_SECONDS (default 20)
# from the committed seeds plus the committed regression inputs. Fails on any crash.
set -euo pipefail
cd "$(dirname "$0")"
seconds=${SMOKE_SECONDS:-20}
targets=(run_toml imu_csv odometer_csv csv_records udp_frame)
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --version 0.13.2 --locked
start=$(date +%s)
cargo fuzz build -O -a -s none --target-dir target/none
echo "== smoke: build took $(($(date +%s) - start)) s"
fail=0
for t in "${targets[@]}"; do
    # A scratch corpus so neither the committed seeds nor corpus-work/ change. The
    # regression inputs are copied into it rather than passed as a corpus directory:
    # libFuzzer writes new inputs into the first directory it is given, and cargo-fuzz
    # puts libFuzzer arguments before its own corpus directories.
    work=$(mktemp -d)
    mkdir -p "$work/$t"
    if [ -d "artifacts-regressions/$t" ]; then
        cp artifacts-regressions/"$t"/* "$work/$t/"
    fi
    if ! FUZZ_WORK=$work ./run.sh "$t" "$seconds" >"/tmp/pignav-fuzz-smoke-$t.log" 2>&1; then
        echo "== smoke: $t FAILED (log: /tmp/pignav-fuzz-smoke-$t.log)"
        grep -E 'panicked|SUMMARY|Test unit written' "/tmp/pignav-fuzz-smoke-$t.log" | head -5 || true
        fail=1
    fi
    tail -1 "/tmp/pignav-fuzz-smoke-$t.log"
    rm -rf "$work"
done
echo "== smoke: total $(($(date +%s) - start)) s"
exit "$fail"
