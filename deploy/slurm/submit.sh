#!/usr/bin/env bash
# Submits a study as a Slurm array of N shards plus a dependent aggregation:
#   deploy/slurm/submit.sh STUDY OUT N [extra sbatch options...]
# Results land in OUT/all (runs.parquet, summary.parquet, summary.csv, ...).
# Tasks run `exec scara-mc`, so the TERM that --signal=B:TERM sends reaches it.
set -euo pipefail
study="$1" out="$2" n="$3"
shift 3
here="$(cd "$(dirname "$0")" && pwd)"
mkdir -p "$out"
array=$(sbatch --parsable --array="1-$n" --export="ALL,STUDY=$study,OUT=$out" "$@" "$here/sweep.sbatch")
# afterany: the aggregation runs even if a task failed or timed out, and then
# names the shards that are missing (resume those and aggregate again).
sbatch --parsable --dependency="afterany:${array%%;*}" --export="ALL,OUT=$out" "$@" "$here/aggregate.sbatch"
echo "array job $array; aggregation waits for it; results in $out/all"
