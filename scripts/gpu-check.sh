#!/usr/bin/env bash
# One check of the GPU path on a machine with a GPU (sized for ~8 minutes
# on an NVIDIA H100 with a warm or vendored cargo build):
#   1. builds the release binary and the tests,
#   2. runs the GPU tests (layout, parity against the f32 CPU engine,
#      batching, bit-identical reruns) on the machine's best adapter,
#   3. times the GPU and the f32 CPU path at 10^4, 10^5 and 10^6 instances
#      × 1,000 steps, and a 10^6-instance study end to end,
#   4. prints a short table.
# Output also goes to ${OUT:-gpu-check-out}/ (logs, bench output, run.json).
# SIZES and STUDY override the instance counts and the end-to-end study
# (e.g. SIZES="1000 2000" for a try on lavapipe).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-gpu-check-out}"
sizes="${SIZES:-10000 100000 1000000}"
study="${STUDY:-studies/million.toml}"
mkdir -p "$out"
export CI=true   # GPU tests fail rather than skip when no adapter opens

if [ -d device-pack ] && [ -z "${BIN:-}" ]; then
    # Prebuilt by scripts/device-pack.sh (a machine without crates.io access).
    mkdir -p /tmp/scara-mc-bin
    gunzip -c device-pack/scara-mc.gz > /tmp/scara-mc-bin/scara-mc
    gunzip -c device-pack/tests.gz > /tmp/scara-mc-bin/tests
    chmod +x /tmp/scara-mc-bin/*
    BIN=/tmp/scara-mc-bin/scara-mc
    TEST_BIN=/tmp/scara-mc-bin/tests
fi
if [ -z "${BIN:-}" ]; then
    echo "== build"
    cargo build --release --bins --tests 2>&1 | tail -3
    BIN="${CARGO_TARGET_DIR:-target}/release/scara-mc"
    TEST_BIN=$(ls -t "${CARGO_TARGET_DIR:-target}"/release/deps/tests-* | grep -v '\.d$' | head -1)
fi
bin="$BIN"
"$bin" adapters | tee "$out/adapters.txt"

echo "== GPU tests"
export SCARA_MC_REPO="$PWD" SCARA_MC_SCRATCH="$out/scratch"
timeout 240 "$TEST_BIN" gpu:: --nocapture --test-threads 1 2>&1 | tee "$out/gpu-tests.log" | grep -E "GPU|test result|panicked|FAILED" || true

echo "== benchmarks (1,000 steps)"
for n in $sizes; do
    # The CPU path only below 10^6 instances: 10^6 would take minutes.
    backend=both
    if [ "$n" -ge 1000000 ]; then backend=gpu; fi
    timeout 120 "$bin" bench --backend "$backend" --precision f32 --threads 0 --instances "$n" --steps 1000 \
        | tee "$out/bench-$n.txt"
done

echo "== $study end to end"
rm -rf "$out/study"
start=$(date +%s.%N)
timeout 120 "$bin" run "$study" --backend gpu --out "$out/study" --quiet > "$out/study.txt"
end=$(date +%s.%N)
study_s=$(awk -v a="$start" -v b="$end" 'BEGIN { printf "%.2f", b - a }')

echo
echo "== summary"
printf "%-10s %-12s %s\n" instances backend instance-steps/s
for n in $sizes; do
    awk -v n="$n" '/^gpu  /{print n, "gpu", $(NF-1)} /^cpu-f32/{print n, "cpu-f32", $NF}' "$out/bench-$n.txt" \
        | while read -r a b c; do printf "%-10s %-12s %s\n" "$a" "$b" "$c"; done
done
grep -h "FMA loop on this adapter" "$out"/bench-*.txt | tail -1
echo "$study end to end (process start to files written): ${study_s} s; split in $out/study/run.json:"
grep -E '"(expand|simulation|tables|write)_seconds"' "$out/study/run.json"
grep -E "test result|GPU \(" "$out/gpu-tests.log" || true
