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
set -euo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-gpu-check-out}"
mkdir -p "$out"
export CI=true   # GPU tests fail rather than skip when no adapter opens

echo "== build"
cargo build --release --bins --tests 2>&1 | tail -3
bin="${CARGO_TARGET_DIR:-target}/release/scara-mc"
"$bin" adapters | tee "$out/adapters.txt"

echo "== GPU tests"
timeout 240 cargo test --release --test tests gpu:: -- --nocapture --test-threads 1 2>&1 | tee "$out/gpu-tests.log" | grep -E "GPU|test result|panicked|FAILED" || true

echo "== benchmarks (1,000 steps)"
for n in 10000 100000 1000000; do
    # The CPU path only at 10^4 and 10^5 instances: 10^6 would take minutes.
    backend=both
    if [ "$n" = 1000000 ]; then backend=gpu; fi
    timeout 120 "$bin" bench --backend "$backend" --precision f32 --threads 0 --instances "$n" --steps 1000 \
        | tee "$out/bench-$n.txt"
done

echo "== 10^6-instance study end to end"
rm -rf "$out/million"
start=$(date +%s.%N)
timeout 120 "$bin" run studies/million.toml --backend gpu --out "$out/million" --quiet > "$out/million.txt"
end=$(date +%s.%N)
study_s=$(echo "$end - $start" | bc)

echo
echo "== summary"
printf "%-10s %-12s %s\n" instances backend instance-steps/s
for n in 10000 100000 1000000; do
    awk -v n="$n" '/^gpu  /{print n, "gpu", $(NF-1)} /^cpu-f32/{print n, "cpu-f32", $NF}' "$out/bench-$n.txt" \
        | while read -r a b c; do printf "%-10s %-12s %s\n" "$a" "$b" "$c"; done
done
grep -h "FMA loop on this adapter" "$out"/bench-*.txt | tail -1
echo "10^6-instance study (studies/million.toml), end to end incl. aggregation: ${study_s} s"
grep -E "test result|GPU \(" "$out/gpu-tests.log" || true
