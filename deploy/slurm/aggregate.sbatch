#!/usr/bin/env bash
# Merges the shards of sweep.sbatch into $OUT/all once every array task has
# finished (submit.sh submits it with --dependency=afterok:<array job>).
#SBATCH --job-name=scara-mc-aggregate
#SBATCH --cpus-per-task=4
#SBATCH --time=01:00:00
#SBATCH --output=%x-%j.out
set -euo pipefail
: "${OUT:?set OUT to the output folder}"
bin="${SCARA_MC:-scara-mc}"
exec "$bin" aggregate "$OUT"/shard-* --out "$OUT/all" --force
