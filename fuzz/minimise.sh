#!/usr/bin/env bash
# Minimises what the fuzzer found into the committed corpus: fuzz/minimise.sh TARGET...
# For each target, drops the previous minimised inputs of corpus/TARGET (40-hex names),
# then merges $FUZZ_WORK/TARGET (default corpus-work/) into corpus/TARGET with libFuzzer's
# greedy set cover over edges only (-use_counters=0 -use_cmp=0): the named seeds stay,
# and the fewest inputs that reach every further edge are added under their SHA-1 names.
# Hit-count and comparison features are not kept, which is what keeps the corpus small
# (run_toml: 394 inputs, 33 KB, for 3021 of the work corpus's 3025 edges; the work corpus
# had 8204 inputs, the full-feature merge 918).
set -euo pipefail
cd "$(dirname "$0")"
flags=(-O -a -s none --target-dir target/none)
for target in "$@"; do
    work=${FUZZ_WORK:-corpus-work}/$target
    find "corpus/$target" -type f -regextype posix-extended -regex '.*/[0-9a-f]{40}' -delete
    cargo fuzz run "${flags[@]}" "$target" "corpus/$target" "$work" -- \
        -set_cover_merge=1 -use_counters=0 -use_cmp=0 2>&1 | grep -E '^MERGE-OUTER: [0-9]+ new files' || true
    n=$(find "corpus/$target" -type f | wc -l)
    bytes=$(cat "corpus/$target"/* | wc -c)
    echo "== $target: corpus/$target has $n files, $bytes bytes"
done
