#!/usr/bin/env bash
# Packs what scripts/gpu-check.sh needs on a GPU machine that reaches no
# package registry, into device-pack/ (git-ignored, carried there):
#   - the release binary and the test binary, built here, stripped, gzipped;
#   - gl/: Debian's Vulkan loader and GL dispatch libraries (.deb), which
#     such a machine lacks; the check unpacks them with dpkg -x.
# About 47 MB in all, inside the 64 MiB a device call may carry.
set -euo pipefail
cd "$(dirname "$0")/.."
target="${CARGO_TARGET_DIR:-target}"
cargo build --release --bins --tests 2>&1 | tail -2
tests=$(ls -t "$target"/release/deps/tests-* | grep -v '\.d$' | head -1)
mkdir -p device-pack/gl
for pair in "scara-mc:$target/release/scara-mc" "tests:$tests"; do
    name="${pair%%:*}"
    src="${pair#*:}"
    cp "$src" "device-pack/$name"
    strip "device-pack/$name"
    gzip -f "device-pack/$name"
done
apt_opts=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64-lists)
mkdir -p /tmp/amd64-lists/partial
apt-get "${apt_opts[@]}" update -qq
(cd device-pack/gl && rm -f ./*.deb && apt-get "${apt_opts[@]}" download -qq \
    libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)
du -sh device-pack
ls -la device-pack device-pack/gl
