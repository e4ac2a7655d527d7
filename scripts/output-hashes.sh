#!/usr/bin/env bash
# Runs the refactoring check studies (paper, gains, mixed) on the f64 and f32
# CPU engines (and the GPU path where an adapter opens) and prints the
# SHA-256 of every output file that must not change when the code is
# reorganised. run.json, manifest.json and the folder lock are left out:
# they record wall times, the git commit and the writer's PID.
#
#   scripts/output-hashes.sh target/release/scara-mc > before.txt
#   ... change the code, rebuild ...
#   scripts/output-hashes.sh target/release/scara-mc > after.txt && diff before.txt after.txt
set -uo pipefail
bin="${1:?usage: output-hashes.sh PATH/TO/scara-mc [OUTDIR]}"
out="${2:-$(mktemp -d)}"
mkdir -p "$out"
cd "$(dirname "$0")/.."
runs=("cpu f64" "cpu f32")
if [ "${WITH_GPU:-1}" = 1 ] && [ -n "$("$bin" adapters 2>/dev/null)" ]; then runs+=("gpu f32"); fi
for study in paper gains mixed; do
    for r in "${runs[@]}"; do
        set -- $r
        dir="$out/$study-$1-$2"
        "$bin" run "studies/$study.toml" --out "$dir" --force --quiet --backend "$1" --precision "$2" >/dev/null 2>"$dir.log" \
            || { echo "FAILED $study $1 $2 (see $dir.log)"; continue; }
        "$bin" plot "$dir" >/dev/null 2>>"$dir.log" || echo "FAILED plot $study $1 $2"
        (cd "$dir" && find . -type f ! -name run.json ! -name manifest.json ! -name .scara-mc.lock ! -path './parts/*' -print0 \
            | sort -z | xargs -0 sha256sum | sed "s|  \./|  $study-$1-$2/|")
    done
done
