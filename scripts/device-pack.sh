#!/usr/bin/env bash
# Builds the release binary and the test binary here and packs them,
# stripped and gzipped (~46 MB), into device-pack/ (git-ignored), for a GPU
# machine that cannot reach crates.io: carry device-pack/ there and run
# scripts/gpu-check.sh, which uses the pack when it finds it.
set -euo pipefail
cd "$(dirname "$0")/.."
target="${CARGO_TARGET_DIR:-target}"
cargo build --release --bins --tests 2>&1 | tail -2
tests=$(ls -t "$target"/release/deps/tests-* | grep -v '\.d$' | head -1)
mkdir -p device-pack
for pair in "scara-mc:$target/release/scara-mc" "tests:$tests"; do
    name="${pair%%:*}"
    src="${pair#*:}"
    cp "$src" "device-pack/$name"
    strip "device-pack/$name"
    gzip -f "device-pack/$name"
done
ls -la device-pack
