// shaders/stages/tally.wgsl (joined in order by gpu::shader_source).
// Rust twin: `add_instance` in src/results/tally.rs; the bins are laid out
// by src/engine/gpu_tally.rs (TallyBins), which reads them back.

// The tally pass: after a batch's last step, one invocation per instance
// adds it to its cell's counts for every evaluated setting (docs/MODEL.md
// §11.4), so the host reads back a chunk's bins instead of every
// instance's evaluation words. The bins are u32: each counts instances of
// one chunk, and a chunk holds fewer than 2^32 (the host checks).
//
// A cell's bins: [n_faulty, n_diverged], then per setting (in the
// evaluation's order) 1 + 4 · steps words: the alarms within the
// deadline, then four histograms over 0..steps: the fault-free exposure
// of the runs without and with a false alarm, and the detection delay of
// the detected runs whose alarm names a wrong and a right joint.

struct TallyKey {
    bins: u32,
    deadline_end: u32,
}

@group(0) @binding(8) var<storage, read> tally_keys: array<TallyKey>;
@group(0) @binding(9) var<storage, read_write> bins: array<atomic<u32>>;

// The settings an instance of `rule` evaluates (EvalGrid::len).
fn settings_of(rule: u32) -> u32 {
    if rule == RULE_THRESHOLD {
        return g.eval_h * g.eval_lambda;
    }
    if rule == RULE_CLASSIFIER {
        return g.eval_h;
    }
    return g.eval_cusum;
}

// Adds one to histogram `which` of a setting whose bins begin at `base`.
// A value is below `steps` (an alarm is at a step below it, exposure ends
// by it and starts at 1 or later); the clamp only keeps the index inside
// the buffer, which the shader does not bounds-check.
fn count_value(base: u32, which: u32, value: u32) {
    atomicAdd(&bins[base + 1u + which * g.steps + min(value, g.steps - 1u)], 1u);
}

@compute @workgroup_size(WORKGROUP)
fn tally(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = gid.x;
    if n >= g.count {
        return;
    }
    let p = params[n];
    let key = tally_keys[n];
    let diverged_step = states[n].diverged_step;
    let faulty = p.kind != FAULT_NONE;
    let k_f = p.onset_step;
    let first_armed = max(p.arm_step, 1u);
    let run_end = select(g.steps, diverged_step, diverged_step != NO_STEP);
    let watch_end = min(select(g.steps, k_f, faulty), run_end);
    if faulty {
        atomicAdd(&bins[key.bins], 1u);
    }
    if diverged_step != NO_STEP {
        atomicAdd(&bins[key.bins + 1u], 1u);
    }
    let alarms = n * g.eval_stride + EV_RING + 6u * g.eval_h_max + max(g.eval_h, 1u);
    let per_setting = 1u + 4u * g.steps;
    let settings = settings_of(p.rule);
    for (var i = 0u; i < settings; i++) {
        let w = evals[alarms + i];
        let base = key.bins + 2u + i * per_setting;
        var end = watch_end;
        var false_alarm = 0u;
        if w != NO_STEP {
            let k = w / 8u;
            let channel = w % 8u;
            end = min(watch_end, k + 1u);
            false_alarm = select(0u, 1u, !faulty || k < k_f);
            if k >= k_f && k < key.deadline_end {
                atomicAdd(&bins[base], 1u);
            }
            if faulty && k >= k_f {
                // The joint the alarm names: the class itself for the classifier.
                let joint = select(channel % 3u + 1u, channel, p.rule == RULE_CLASSIFIER);
                let right = select(0u, 1u, ((p.joint_mask >> (joint - 1u)) & 1u) != 0u);
                count_value(base, 2u + right, k - k_f);
            }
        }
        count_value(base, false_alarm, select(0u, end - first_armed, end > first_armed));
    }
}
