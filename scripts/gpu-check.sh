#!/usr/bin/env bash
# The GPU check: one command, sized for one 10-minute device call, that
# keeps going past a failed step and leaves its figures in a few files.
#
# Here, once:   scripts/device-pack.sh          (binaries + Vulkan loader debs)
# There:        bash scripts/gpu-check.sh        (device call: carry ["device-pack"],
#                                                  timeout_s 590)
# Rehearsal on lavapipe here, the same script at small sizes:
#   SIZES="2000 4000" STUDY_REPLICATES=400 OUT=/tmp/gpu-check bash scripts/gpu-check.sh
#
# Steps, each under its own timeout (they add up to under 570 s):
#   loader    bring the Vulkan loader (device-pack/gl/*.deb) if the machine
#             has none, and name the NVIDIA ICD where there is one;
#   adapters  what wgpu finds;
#   tests     the GPU tests (layout, constants, parity with the f32 CPU
#             engine, batching, bit-identical reruns);
#   bench     the GPU at each of SIZES instances x 1,000 steps (kernel-only
#             rate by timestamps beside the end-to-end one; where the adapter
#             has SHADER_INT64, Philox's 64-bit and 16-bit-halves forms both)
#             and the f32 CPU engine in the same run below 10^6 instances;
#   study     studies/million.toml (10^6 instances x 1,000 steps): first
#             simulated alone (`bench --study`), then run end to end, with
#             run.json's split; wall_seconds minus the first is the host share.
# Files in $OUT (default gpu-check-out/): summary.txt (one line per step and
# the figures), log.txt (everything), run.json (the study's), tests.log.
set -uo pipefail
cd "$(dirname "$0")/.."
# Mesa warns on every device it opens without one, which splits the test
# lines tests.log is cut from.
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
    XDG_RUNTIME_DIR=$(mktemp -d)
    export XDG_RUNTIME_DIR
fi
out="${OUT:-gpu-check-out}"
sizes="${SIZES:-10000 100000 1000000}"
mkdir -p "$out"
log="$out/log.txt"
summary="$out/summary.txt"
: >"$log"
: >"$summary"
export CI=true # the GPU tests fail rather than skip when no adapter opens

note() { echo "$*" | tee -a "$summary"; }
# step NAME SECONDS COMMAND...: runs it under a timeout, logs it, records PASS/FAIL.
step() {
    local name="$1" secs="$2"
    shift 2
    echo "== $name ($*)" >>"$log"
    local t0 rc
    t0=$(date +%s.%N)
    timeout "$secs" "$@" >>"$log" 2>&1
    rc=$?
    local dt
    dt=$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
    if [ $rc -eq 0 ]; then note "PASS $name (${dt} s)"; else note "FAIL $name (rc $rc after ${dt} s; see log.txt)"; fi
    return $rc
}

# -- loader: the Vulkan loader and GL dispatch libraries, where missing.
if ! ldconfig -p 2>/dev/null | grep -q libvulkan.so.1; then
    if ls device-pack/gl/*.deb >/dev/null 2>&1; then
        for f in device-pack/gl/*.deb; do dpkg -x "$f" /; done
        ldconfig
        note "loader: unpacked $(ls device-pack/gl/*.deb | wc -l) packages from device-pack/gl"
    else
        note "loader: none on this machine and no device-pack/gl (run scripts/device-pack.sh here first)"
    fi
fi
icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [ -f "$icd" ]; then
    export VK_DRIVER_FILES="$icd" VK_ICD_FILENAMES="$icd"
    egl=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
    [ -f "$egl" ] && export __EGL_VENDOR_LIBRARY_FILENAMES="$egl"
    note "loader: NVIDIA ICD $icd"
fi
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>&1 | sed 's/^/gpu: /' | tee -a "$summary"

# -- binaries: the pack if there is one (no registry there), else a build.
if [ -f device-pack/scara-mc.gz ] && [ -z "${BIN:-}" ]; then
    mkdir -p /tmp/scara-mc-bin
    gunzip -c device-pack/scara-mc.gz >/tmp/scara-mc-bin/scara-mc
    gunzip -c device-pack/tests.gz >/tmp/scara-mc-bin/tests
    chmod +x /tmp/scara-mc-bin/*
    BIN=/tmp/scara-mc-bin/scara-mc
    TEST_BIN=/tmp/scara-mc-bin/tests
fi
if [ -z "${BIN:-}" ]; then
    step build 900 cargo build --release --bins --tests
    BIN="${CARGO_TARGET_DIR:-target}/release/scara-mc"
    TEST_BIN=$(ls -t "${CARGO_TARGET_DIR:-target}"/release/deps/tests-* | grep -v '\.d$' | head -1)
fi

step adapters 30 "$BIN" adapters
grep -E "Vulkan|Metal|Dx12|Gl" "$log" | grep -v "^==" | sed 's/^/adapter: /' >>"$summary"

export SCARA_MC_REPO="$PWD" SCARA_MC_SCRATCH="$out/scratch"
step tests 120 "$TEST_BIN" gpu:: --nocapture --test-threads 1
# A test's own output (--nocapture) lands between its name and its verdict.
grep -E "^test |^(ok|FAILED)$|GPU|llvmpipe|NVIDIA|panicked" "$log" >"$out/tests.log" 2>/dev/null
grep -E "test result" "$log" | tail -1 | tee -a "$summary"

for n in $sizes; do
    backend=both
    if [ "$n" -ge 1000000 ]; then backend=gpu; fi # the CPU would take minutes there
    mark=$(wc -l <"$log")
    step "bench $n" 80 "$BIN" bench --backend "$backend" --precision f32 --threads 0 --instances "$n" --steps 1000
    tail -n +"$mark" "$log" | grep -E "^(gpu |kernel |cpu-f32)|Philox|FMA loop on this adapter" | sed "s/^/bench $n: /" >>"$summary"
done

# The end-to-end study: 10^6 instances unless STUDY_REPLICATES shrinks it.
study=studies/million.toml
if [ -n "${STUDY_REPLICATES:-}" ]; then
    study="$out/million-small.toml"
    sed "s/^replicates = .*/replicates = $STUDY_REPLICATES/" studies/million.toml >"$study"
fi
rm -rf "$out/study"
# The simulation alone (expansion included, nothing written): the run's wall
# time minus this is its host share.
mark=$(wc -l <"$log")
step "study simulation only" 50 "$BIN" bench --study "$study" --backend gpu
tail -n +"$mark" "$log" | grep -E "^gpu " | sed "s/^/study simulation only: /" >>"$summary"
if step "study $(grep '^replicates' "$study")" 120 "$BIN" run "$study" --backend gpu --out "$out/study" --quiet; then
    cp "$out/study/run.json" "$out/run.json"
    grep -E '"(instances_computed|prepare_seconds|simulation_seconds|tables_seconds|expand_seconds|write_seconds|wall_seconds|instance_steps_per_second)"' \
        "$out/run.json" | sed 's/^ */study: /' >>"$summary"
fi
rm -rf "$out/study" "$out/scratch" "$out/million-small.toml"

echo
echo "== summary ($summary)"
cat "$summary"
! grep -q "^FAIL" "$summary"
