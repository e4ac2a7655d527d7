#!/usr/bin/env bash
# A run's host share: its wall time minus the simulation alone, measured in
# alternating pairs on the same machine (`bench study`: the study's
# instances expanded and simulated chunk by chunk as `run` does, nothing
# written; then `run` of the same study into a scratch folder).
#
#   scripts/host-share.sh [STUDY] [PAIRS] [run options...]
#   scripts/host-share.sh studies/million_short.toml 3 --backend cpu --precision f32
set -euo pipefail
cd "$(dirname "$0")/.."
study="${1:-studies/million_short.toml}"
pairs="${2:-3}"
shift $(($# < 2 ? $# : 2))
opts=("$@")
[ ${#opts[@]} -gt 0 ] || opts=(--backend cpu --precision f32)
bin="${BIN:-${CARGO_TARGET_DIR:-target}/release/scara-mc}"
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
bench_opts=()
for ((i = 0; i < ${#opts[@]}; i++)); do
    case "${opts[$i]}" in --backend | --precision | --threads | --adapter | --chunk) bench_opts+=("${opts[$i]}" "${opts[$((i + 1))]}"); i=$((i + 1)) ;; esac
done
echo "study $study; options ${opts[*]}"
# in_run_sim_s: run.json's simulation_seconds, the simulation's share of the
# run as it ran beside the writing (so slowed by it where cores are shared).
# host_cpu_s: the run's processor time (user + system, the whole process)
# minus that of `bench study`: the writing's work, which the wall time
# shows only in part where it overlaps the simulation, and which a machine
# whose speed drifts scatters less than the wall time.
printf "%-6s %14s %12s %12s %14s %11s\n" pair simulation_s run_wall_s host_share_s in_run_sim_s host_cpu_s
shares=()
cpus=()
TIMEFORMAT='%U %S'
for ((k = 1; k <= pairs; k++)); do
    sim_cpu=$({ time "$bin" bench study "$study" "${bench_opts[@]}" >"$out/bench.txt" 2>/dev/null; } 2>&1)
    sim=$(awk 'NR > 1 { print $2; exit }' "$out/bench.txt")
    rm -rf "$out/run"
    run_cpu=$({ time "$bin" run "$study" --out "$out/run" --quiet "${opts[@]}" >/dev/null 2>&1; } 2>&1)
    wall=$(grep '"wall_seconds"' "$out/run/run.json" | tr -dc '0-9.')
    in_run=$(grep '"simulation_seconds"' "$out/run/run.json" | tr -dc '0-9.')
    share=$(echo "$wall - $sim" | bc -l)
    cpu=$(echo "$run_cpu $sim_cpu" | awk '{ print $1 + $2 - $3 - $4 }')
    shares+=("$share")
    cpus+=("$cpu")
    printf "%-6s %14.3f %12.3f %12.3f %14.3f %11.3f\n" "$k" "$sim" "$wall" "$share" "$in_run" "$cpu"
done
# The pairs scatter (the simulation alone varies from run to run): say how much.
summarise() {
    sort -g | awk -v what="$1" '{ v[NR] = $1 } END {
        m = (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2
        printf "%s over %d pairs: median %.3f s, range %.3f to %.3f s\n", what, NR, m, v[1], v[NR] }'
}
printf "%s\n" "${shares[@]}" | summarise "host share"
printf "%s\n" "${cpus[@]}" | summarise "host processor time"
