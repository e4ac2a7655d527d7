// shaders/stages/state.wgsl (joined in order by gpu::shader_source).
// Rust twin: LaneState with to_lanes/from_lanes and State32::initial in
// src/engine/layout.rs.

fn hits(p: Params, j: u32) -> bool {
    return (p.joint_mask & (1u << j)) != 0u;
}

// ---- The step, stage by stage (the order of src/engine/lanes.rs) ----

// One instance's State while a dispatch runs, with vectors for its arrays.
struct Live {
    dq: vec3<f32>,
    dqd: vec3<f32>,
    tau_prev: vec3<f32>,
    dqm_prev: vec3<f32>,
    dqm_prev2: vec3<f32>,
    frozen: vec3<f32>,
    dpred: array<f32, 6>,
    counts: array<f32, 6>,
    cusum: array<f32, 6>,
    pre_sq: vec4<f32>,
    post_sq: vec4<f32>,
    post_max: vec4<f32>,
    meas_sq: vec4<f32>,
    tau_sq: vec3<f32>,
    tau_peak: vec3<f32>,
    tau_tv: vec3<f32>,
    s: State,
}

fn a4(a: array<f32, 4>) -> vec4<f32> {
    return vec4<f32>(a[0], a[1], a[2], a[3]);
}

fn b4(v: vec4<f32>) -> array<f32, 4> {
    return array<f32, 4>(v.x, v.y, v.z, v.w);
}

fn load(s: State) -> Live {
    return Live(v3(s.dq), v3(s.dqd), v3(s.tau_prev), v3(s.dqm_prev), v3(s.dqm_prev2), v3(s.frozen), s.dpred,
        s.counts, s.cusum, a4(s.pre_sq), a4(s.post_sq), a4(s.post_max), a4(s.meas_sq), v3(s.tau_sq),
        v3(s.tau_peak), v3(s.tau_tv), s);
}

fn store(l: Live) -> State {
    var s = l.s;
    s.dq = a3(l.dq);
    s.dqd = a3(l.dqd);
    s.tau_prev = a3(l.tau_prev);
    s.dqm_prev = a3(l.dqm_prev);
    s.dqm_prev2 = a3(l.dqm_prev2);
    s.frozen = a3(l.frozen);
    s.dpred = l.dpred;
    s.counts = l.counts;
    s.cusum = l.cusum;
    s.pre_sq = b4(l.pre_sq);
    s.post_sq = b4(l.post_sq);
    s.post_max = b4(l.post_max);
    s.meas_sq = b4(l.meas_sq);
    s.tau_sq = a3(l.tau_sq);
    s.tau_peak = a3(l.tau_peak);
    s.tau_tv = a3(l.tau_tv);
    return s;
}

// The state at k = 0 (State32::initial).
fn initial(p: Params, qd_ref0: vec3<f32>) -> State {
    var s: State;
    s.dqd = a3(select(vec3<f32>(0.0), -qd_ref0, p.start_at_rest != 0u));
    s.frozen_step = NO_STEP;
    s.alarm_step = NO_STEP;
    s.switch_step = NO_STEP;
    s.diverged_step = NO_STEP;
    s.alive = 1u;
    return s;
}

