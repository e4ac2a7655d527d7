#!/usr/bin/env bash
# The GPU check: one command, sized for one 10-minute device call, that
# keeps going past a failed step and leaves its figures in a few files.
#
# Here, once:   scripts/device-pack.sh          (binaries + Vulkan loader debs)
# There:        bash scripts/gpu-check.sh        (device call: carry ["device-pack"],
#                                                  timeout_s 590)
# Rehearsal on lavapipe here, the same script at small sizes:
#   SIZES="2000 4000" STUDY_REPLICATES=400 EVAL_REPLICATES=5000 OUT=/tmp/gpu-check bash scripts/gpu-check.sh
#
# Steps, each under its own timeout, all of them inside BUDGET_S (565 s: a
# step that would overrun it gets what is left, or is skipped):
#   loader    bring the Vulkan loader (device-pack/gl/*.deb) if the machine
#             has none, and name the NVIDIA ICD where there is one;
#   smoke     64 instances x 10 steps (20 s): a hang or a driver that cannot
#             compile the shader shows here, not in the long steps. The
#             adapter must be Vulkan (WGPU_BACKEND=vulkan keeps GL out) and,
#             where nvidia-smi exists, NVIDIA; else FAIL, and nothing more
#             runs. Its name goes to every later step (--adapter,
#             SCARA_MC_ADAPTER for the tests);
#   adapters  what wgpu finds;
#   tests     the GPU tests (layout, constants, parity with the f32 CPU
#             engine, batching and workgroup size, bit-identical reruns, the
#             wait's timeout);
#   bench     the GPU at each of SIZES instances x 1,000 steps after a
#             second's warm-up (kernel-only rate by timestamps, with refused
#             pairs counted, beside the end-to-end one; the compile on its
#             own line; where the adapter has SHADER_INT64, Philox's 64-bit
#             and 16-bit-halves forms both) and the f32 CPU engine in the
#             same run below 10^6 instances; nvidia-smi's SM clock,
#             persistence mode and temperature after each size;
#   occupancy kernel time at 1, 2, 4, 8, 16 workgroups per SM x 200 steps,
#             for each workgroup size in OCC_WORKGROUPS (64 32 128); the knee
#             bounds the registers per invocation;
#   study     studies/million.toml (10^6 instances x 1,000 steps): first
#             simulated alone (`bench study`, twice in one process, the
#             second kept), then run end to end with run.json's split; the
#             host share is the run's wall time less its compile and less
#             the simulation alone, on the same nets;
#   evaluate  studies/evaluate_million.toml (10^6 instances x 300 settings x
#             200 steps, [output] runs = false): the simulation alone, then
#             run end to end on the GPU and on the f32 CPU engine: wall
#             time, host share, readback bytes per instance (EVAL_REPLICATES
#             shrinks it per case).
# Files in $OUT (default gpu-check-out/): summary.txt (one line per step and
# the figures, always in this order), log.txt (everything), run.json (the
# study's), tests.log.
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

budget="${BUDGET_S:-565}"
began=$(date +%s)
note() { echo "$*" | tee -a "$summary"; }
# step NAME SECONDS COMMAND...: runs it under a timeout (cut to what is left
# of the budget), logs it, records PASS/FAIL/SKIP.
step() {
    local name="$1" secs="$2"
    shift 2
    local left=$((budget - ($(date +%s) - began)))
    if [ "$left" -lt 5 ]; then
        note "SKIP $name (the check's $budget s are spent)"
        return 1
    fi
    [ "$secs" -gt "$left" ] && secs=$left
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
# figures PREFIX MARK PATTERN: the log's lines since MARK that match, as
# summary lines, or one line saying there were none (so that two summaries
# line up).
figures() {
    local prefix="$1" mark="$2" pattern="$3" lines
    lines=$(tail -n +"$((mark + 1))" "$log" | grep -E "$pattern" | sed "s/^/$prefix: /")
    if [ -n "$lines" ]; then echo "$lines" >>"$summary"; else echo "$prefix: (no figures)" >>"$summary"; fi
}
# The GPU's clocks and state, where nvidia-smi exists.
clocks() {
    command -v nvidia-smi >/dev/null || return 0
    nvidia-smi --query-gpu=clocks.sm,clocks.max.sm,persistence_mode,temperature.gpu,power.draw --format=csv,noheader 2>&1 \
        | sed "s/^/$1: sm clock, max sm clock, persistence, temperature, power: /" >>"$summary"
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

# The budget counts from here: a build, where there was one, is not the check.
began=$(date +%s)

# -- smoke: the adapter and a tiny run, before anything long.
export WGPU_BACKEND="${WGPU_BACKEND:-vulkan}"
mark=$(wc -l <"$log")
step smoke 20 "$BIN" bench smoke
smoke_rc=$?
figures smoke "$mark" "^(gpu adapter|smoke) "
line=$(tail -n +"$((mark + 1))" "$log" | grep -m1 "^gpu adapter: ")
adapter=$(echo "$line" | sed -n 's/^gpu adapter: \(.*\) (\([A-Za-z0-9]*\), [A-Za-z]*) \[.*$/\1/p')
backend=$(echo "$line" | sed -n 's/^gpu adapter: .* (\([A-Za-z0-9]*\), [A-Za-z]*) \[.*$/\1/p')
why=""
if [ $smoke_rc -ne 0 ]; then why="the smoke run did not pass (rc $smoke_rc; log.txt has its output)"
elif [ "$backend" != Vulkan ]; then why="the adapter is '$adapter' on '$backend', not Vulkan"
elif command -v nvidia-smi >/dev/null && ! echo "$adapter" | grep -qi nvidia; then
    why="nvidia-smi sees a GPU but the adapter is '$adapter' (is the NVIDIA ICD found? VK_DRIVER_FILES=${VK_DRIVER_FILES:-unset})"
fi
if [ -n "$why" ]; then
    note "FAIL adapter: $why; nothing more runs"
    echo
    cat "$summary"
    exit 1
fi
note "adapter: '$adapter' ($backend), passed to every later step"
export SCARA_MC_ADAPTER="$adapter"

step adapters 10 "$BIN" adapters
grep -E "Vulkan|Metal|Dx12|Gl" "$log" | grep -v "^==" | sed 's/^/adapter: /' >>"$summary"

export SCARA_MC_REPO="$PWD" SCARA_MC_SCRATCH="$out/scratch"
step tests 100 "$TEST_BIN" gpu:: --nocapture --test-threads 1
# A test's own output (--nocapture) lands between its name and its verdict.
grep -E "^test |^(ok|FAILED)$|GPU|llvmpipe|NVIDIA|panicked" "$log" >"$out/tests.log" 2>/dev/null
grep -E "test result" "$log" | tail -1 | sed 's/^/tests: /' | tee -a "$summary"

clocks "clocks before bench"
for n in $sizes; do
    backend=both
    if [ "$n" -ge 1000000 ]; then backend=gpu; fi # the CPU would take minutes there
    mark=$(wc -l <"$log")
    step "bench $n" 65 "$BIN" bench engine --backend "$backend" --adapter "$adapter" --precision f32 --threads 0 --instances "$n" --steps 1000
    figures "bench $n" "$mark" "^(warm-up|gpu |kernel |cpu-f32)|compile .* upload|Philox from|FMA loop on this adapter"
    clocks "clocks after bench $n"
done

# -- occupancy: SMs from the GPU's name (nproc on lavapipe), or UNITS.
gpu_name=$(command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name --format=csv,noheader | head -1)
case "${UNITS:-}:$gpu_name" in
    [0-9]*:*) units=${UNITS} ;;
    *H100*PCIe*) units=114 ;;
    *H100* | *H200* | *GH200*) units=132 ;;
    *) units=$(nproc) ;;
esac
source_of_units="from the GPU name, or nproc"
[ -n "${UNITS:-}" ] && source_of_units="UNITS"
note "occupancy: $units compute units ($source_of_units)"
for wg in ${OCC_WORKGROUPS:-64 32 128}; do
    mark=$(wc -l <"$log")
    SCARA_MC_WORKGROUP=$wg step "occupancy workgroup $wg" 25 "$BIN" bench occupancy "$units" --adapter "$adapter" --steps 200
    figures "occupancy workgroup $wg" "$mark" "^occupancy "
done
clocks "clocks after occupancy"

# The end-to-end study: 10^6 instances unless STUDY_REPLICATES shrinks it.
study=studies/million.toml
if [ -n "${STUDY_REPLICATES:-}" ]; then
    study="$out/million-small.toml"
    sed "s/^replicates = .*/replicates = $STUDY_REPLICATES/" studies/million.toml >"$study"
fi
rm -rf "$out/study"
# The simulation alone (expansion included, nothing written), twice in one
# process and the second kept: the run's wall time less its compile and
# less this is its host share.
mark=$(wc -l <"$log")
step "study simulation only" 60 "$BIN" bench study "$study" --backend gpu --adapter "$adapter"
figures "study simulation only" "$mark" "^gpu(-first)? "
sim=$(tail -n +"$((mark + 1))" "$log" | awk '$1 == "gpu" { print $2; exit }')
if step "study $(grep '^replicates' "$study")" 100 "$BIN" run "$study" --backend gpu --adapter "$adapter" --out "$out/study" --quiet; then
    cp "$out/study/run.json" "$out/run.json"
    # In a fixed order, whatever order run.json has them in.
    json_number() { grep -m1 "\"$1\"" "$out/run.json" | sed 's/.*: *//; s/,$//'; }
    for key in instances_computed wall_seconds prepare_seconds simulation_seconds tables_seconds \
        instance_steps_per_second gpu_compile_seconds_total upload compute compute_timestamps \
        timestamps_rejected readback; do
        echo "study: $key $(json_number "$key")" >>"$summary"
    done
    wall=$(json_number wall_seconds)
    compile=$(json_number gpu_compile_seconds_total)
    if [ -n "$sim" ] && [ -n "$wall" ]; then
        awk -v w="$wall" -v c="${compile:-0}" -v s="$sim" \
            'BEGIN { printf "study: host share %.3f s = wall %.3f s - compile %.3f s - simulation alone %.3f s (%.1f %% of the wall time)\n", w - c - s, w, c, s, 100 * (w - c - s) / w }' \
            | tee -a "$summary"
    else
        note "study: host share (no figures)"
    fi
else
    note "study: (no figures)"
fi

# -- evaluate: the trade-off at scale (10^6 instances x 300 settings x 200
# steps, no rows), end to end on the GPU beside the f32 CPU engine: the
# wall time, the host's share (wall less compile less the simulation
# alone), and the evaluation's readback per instance. EVAL_REPLICATES
# shrinks it (per case) for a rehearsal.
eval_study=studies/evaluate_million.toml
if [ -n "${EVAL_REPLICATES:-}" ]; then
    eval_study="$out/evaluate-small.toml"
    sed "s/^replicates = .*/replicates = $EVAL_REPLICATES/" studies/evaluate_million.toml >"$eval_study"
fi
mark=$(wc -l <"$log")
step "evaluate simulation only" 60 "$BIN" bench study "$eval_study" --backend gpu --adapter "$adapter"
figures "evaluate simulation only" "$mark" "^gpu(-first)? "
eval_sim=$(tail -n +"$((mark + 1))" "$log" | awk '$1 == "gpu" { print $2; exit }')
for engine in gpu cpu-f32; do
    case $engine in
        gpu) opts=(--backend gpu --adapter "$adapter") ;;
        *) opts=(--backend cpu --precision f32 --threads 0) ;;
    esac
    rm -rf "$out/evaluate"
    if step "evaluate $engine $(grep '^replicates' "$eval_study")" 120 "$BIN" run "$eval_study" "${opts[@]}" --out "$out/evaluate" --quiet --yes; then
        json_number() { grep -m1 "\"$1\"" "$out/evaluate/run.json" | sed 's/.*: *//; s/,$//'; }
        n=$(json_number instances_computed)
        wall=$(json_number wall_seconds)
        sim=$(json_number simulation_seconds)
        echo "evaluate $engine: instances $n, wall $wall s, simulation in the run $sim s, instance-steps/s $(json_number instance_steps_per_second)" >>"$summary"
        if [ "$engine" = gpu ]; then
            compile=$(json_number gpu_compile_seconds_total)
            evaluation=$(json_number evaluation)
            outcomes=$(json_number outcomes)
            tallied=$(json_number chunks_tallied_on_device)
            tally_s=$(json_number tally)
            awk -v e="${evaluation:-0}" -v o="${outcomes:-0}" -v n="$n" -v t="${tallied:-?}" -v ts="${tally_s:-?}" \
                'BEGIN { printf "evaluate gpu: readback per instance: evaluation %.1f B, outcomes %.1f B (chunks tallied on the device: %s, their tally passes %s s)\n", e / n, o / n, t, ts }' >>"$summary"
            if [ -n "$eval_sim" ]; then
                awk -v w="$wall" -v c="${compile:-0}" -v s="$eval_sim" \
                    'BEGIN { printf "evaluate gpu: host share %.3f s = wall %.3f s - compile %.3f s - simulation alone %.3f s\n", w - c - s, w, c, s }' >>"$summary"
            fi
        fi
    else
        note "evaluate $engine: (no figures)"
    fi
done
rm -rf "$out/evaluate" "$out/evaluate-small.toml"
rm -rf "$out/study" "$out/scratch" "$out/million-small.toml"
note "total $(($(date +%s) - began)) s of the $budget s budget"

echo
echo "== summary ($summary)"
cat "$summary"
! grep -q "^FAIL" "$summary"
