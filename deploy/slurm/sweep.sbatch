#!/usr/bin/env bash
# One shard of a scara-mc study per array task. Submit with submit.sh, or:
#   sbatch --array=1-16 --export=ALL,STUDY=studies/h_tradeoff.toml,OUT=/scratch/ht sweep.sbatch
# Each task K of N runs `scara-mc run --shard K/N` into $OUT/shard-K; a task
# that was pre-empted or requeued resumes its own folder. Set SCARA_MC to the
# binary (default: scara-mc on PATH), CHUNK to the chunk size (default: the
# tool's; every shard of one study must use the same) and SCARA_MC_ARGS to
# more `run` options. Pin the backend (e.g. "--backend gpu --adapter H100" or
# "--backend cpu --precision f32"): a requeued task that lands on another kind
# of node must not switch it, or its folder will refuse to resume.
#SBATCH --job-name=scara-mc-shard
#SBATCH --cpus-per-task=8
#SBATCH --time=04:00:00
#SBATCH --requeue
# SIGTERM well before the time limit: the task finishes its chunk and stops.
#SBATCH --signal=B:TERM@300
#SBATCH --output=%x-%A_%a.out
set -euo pipefail
: "${STUDY:?set STUDY to the study file}"
: "${OUT:?set OUT to the output folder}"
bin="${SCARA_MC:-scara-mc}"
: "${SLURM_ARRAY_TASK_ID:?not an array task (SLURM_ARRAY_TASK_ID is unset)}"
if [ -n "${SHARDS:-}" ]; then
    # Shard K = the task id, of SHARDS: lets a few failed tasks be
    # resubmitted alone (sbatch --array=3,7 --export=ALL,SHARDS=16,...).
    k="$SLURM_ARRAY_TASK_ID"
    n="$SHARDS"
else
    # Slurm's array variables: the task's id, the array's first id and its size.
    k=$(( SLURM_ARRAY_TASK_ID - ${SLURM_ARRAY_TASK_MIN:-1} + 1 ))
    n="${SLURM_ARRAY_TASK_COUNT:?not an array task (SLURM_ARRAY_TASK_COUNT is unset)}"
fi
dir="$OUT/shard-$k"
args=(run "$STUDY" --out "$dir" --shard "$k/$n" --quiet --threads "${SLURM_CPUS_PER_TASK:-0}")
if [ -n "${CHUNK:-}" ]; then args+=(--chunk "$CHUNK"); fi
# shellcheck disable=SC2206
if [ -n "${SCARA_MC_ARGS:-}" ]; then args+=($SCARA_MC_ARGS); fi
if [ -f "$dir/manifest.json" ]; then args+=(--resume); fi
exec "$bin" "${args[@]}"
