#!/usr/bin/env bash
# The f32 engine against the plain JAX peer (scripts/jax_peer.py), in one
# run on this machine's cores: both at INSTANCES x 1,000 steps of the same
# work, then the ratio. Needs `pip install "jax[cpu]"` and a release build.
#   bash scripts/jax-ratio.sh [INSTANCES]      (default 16384)
set -euo pipefail
cd "$(dirname "$0")/.."
n="${1:-16384}"
bin="${SCARA_MC:-${CARGO_TARGET_DIR:-target}/release/scara-mc}"
ref="$(mktemp --suffix=.csv)"
trap 'rm -f "$ref"' EXIT
"$bin" trajectory studies/paper.toml --output "$ref" >/dev/null
jax_line="$(python3 scripts/jax_peer.py --reference "$ref" --instances "$n" --steps 1000)"
echo "$jax_line"
f32_line="$("$bin" bench engine --backend cpu --precision f32 --instances "$n" --steps 1000 | grep -E '^cpu-f32' | tail -1)"
echo "scara-mc f32, all threads: $f32_line"
jax_rate="$(echo "$jax_line" | sed -E 's/.* ([0-9]+) instance-steps\/s.*/\1/')"
f32_rate="$(echo "$f32_line" | awk '{print $NF}')"
python3 -c "print(f'ratio f32 / JAX: {$f32_rate / $jax_rate:.2f}')"
