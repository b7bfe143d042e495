#!/usr/bin/env bash
# Run every cargo-fuzz target in turn for SECONDS each (default 600, the issue's 10 minutes), on the nightly
# toolchain: `bash fuzz/run.sh [SECONDS] [TARGET...]` from the repository root. The corpus of each target starts
# from the valid seeds in fuzz/seeds/<target>/ and the regression inputs in tests/data/fuzz/<target>/ (both
# read-only here: libFuzzer writes new inputs to fuzz/corpus/<target>/, git-ignored). A crash, a timeout (one
# input over 10 s, -timeout) or an out-of-memory (-rss_limit_mb 2048, -malloc_limit_mb 2048) stops the target and
# leaves the input in fuzz/artifacts/<target>/: fix the bug and commit the input under tests/data/fuzz/<target>/,
# where the stable suite (tests/reliability_fuzz.rs) replays it. Each target's last stats line goes to
# fuzz/artifacts/summary.txt.
set -u
cd "$(dirname "$0")/.."
secs=${1:-600}
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    targets=(npy npz ply gaussian_ply pickle pth safetensors depth image gripper segmap pose)
fi
mkdir -p fuzz/artifacts
for t in "${targets[@]}"; do
    mkdir -p "fuzz/corpus/$t" "fuzz/artifacts/$t"
    seeds=("fuzz/seeds/$t")
    [ -d "tests/data/fuzz/$t" ] && seeds+=("tests/data/fuzz/$t")
    log="fuzz/artifacts/$t.log"
    cargo +nightly fuzz run -O "$t" "fuzz/corpus/$t" "${seeds[@]}" -- \
        -max_total_time="$secs" -timeout=10 -rss_limit_mb=2048 -malloc_limit_mb=2048 \
        -artifact_prefix="fuzz/artifacts/$t/" -print_final_stats=1 >"$log" 2>&1
    rc=$?
    echo "$t rc=$rc $(grep -E '^(#[0-9]+|stat::number_of_executed_units|stat::peak_rss_mb)' "$log" | tail -3 | tr '\n' ' ')" \
        | tee -a fuzz/artifacts/summary.txt
done
