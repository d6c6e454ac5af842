#!/usr/bin/env bash
# Fuzzes one target for SECONDS on one core: fuzz/run.sh TARGET SECONDS [libFuzzer args...]
# Targets: run_toml imu_csv odometer_csv csv_records udp_frame. New corpus entries go to
# $FUZZ_WORK/TARGET (default corpus-work/, git-ignored; the committed seeds in
# corpus/TARGET are only read),
# crashes to artifacts/TARGET/, the log to logs/TARGET.log.
# SANITIZER=none (default: stable Rust as is) or SANITIZER=address (needs RUSTC_BOOTSTRAP=1,
# set here; ~6x slower, and the code under test has no unsafe).
set -euo pipefail
cd "$(dirname "$0")"
if [ $# -lt 2 ]; then
    echo "usage: $0 TARGET SECONDS [libFuzzer args...]" >&2
    exit 2
fi
target=$1
seconds=$2
shift 2
sanitizer=${SANITIZER:-none}
if [ "$sanitizer" != none ]; then
    export RUSTC_BOOTSTRAP=1
fi
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --version 0.13.2 --locked
flags=(-O -a -s "$sanitizer" --target-dir "target/$sanitizer")
work=${FUZZ_WORK:-corpus-work}/$target
mkdir -p "$work" logs
cargo fuzz build "${flags[@]}" "$target"
set +e
cargo fuzz run "${flags[@]}" "$target" "$work" "corpus/$target" -- \
    -max_total_time="$seconds" -timeout=10 -print_final_stats=1 "$@" 2>&1 | tee "logs/$target.log"
rc=${PIPESTATUS[0]}
set -e
# The targets' scratch dirs (src/lib.rs) of processes that have ended.
for d in /dev/shm/pignav-fuzz-* "${TMPDIR:-/tmp}"/pignav-fuzz-*; do
    [ -d "$d" ] || continue
    kill -0 "${d##*-}" 2>/dev/null || rm -rf "$d"
done
# One summary line: the last status line of libFuzzer and its final counters.
done_line=$(grep -E '^#[0-9]+' "logs/$target.log" | tail -1 || true)
execs=$(grep -oE 'stat::number_of_executed_units: *[0-9]+' "logs/$target.log" | grep -oE '[0-9]+$' || true)
rate=$(grep -oE 'stat::average_exec_per_sec: *[0-9]+' "logs/$target.log" | grep -oE '[0-9]+$' || true)
echo "== $target: ${seconds}s, exit $rc, execs ${execs:-?}, exec/s ${rate:-?}, last: ${done_line}"
exit "$rc"
