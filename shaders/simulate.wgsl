// One invocation advances one instance through control steps
// [g.step_begin, g.step_end) of docs/MODEL.md §1–10, in f32.
//
// This is the mirror of the f32 lanes engine (src/engine/lanes.rs): the
// same deviation-state form (δq = q − q_ref, every reference difference
// taken in f64 on the host), the same stages in the same order with the same
// operations (docs/ARCHITECTURE.md has the stage table), the polynomial
// sin/cos/tanh/ln of src/engine/simd.rs and the 32-bit Philox of
// src/model/rng.rs. The structs are src/engine/layout.rs, field for field,
// and every tag and limit below is held against its Rust value by a test
// (tests/gpu.rs).
//
// The MLP weights are copied once per workgroup into workgroup memory; the
// layer sizes are pipeline-overridable constants.

override WORKGROUP: u32 = 64u;
// The predictor: INPUTS (q_m, q̇_m, τ) → HIDDEN tanh units → OUTPUTS (q, q̇).
override INPUTS: u32 = 9u;
override HIDDEN: u32 = 15u;
override OUTPUTS: u32 = 6u;
// true: the net predicts the increment (q, q̇)_{k+1} − (q, q̇)_k.
override INCREMENT: bool = false;
// The classifier: 6 normalised residuals → CLS_HIDDEN → 4 scores.
override CLS_HIDDEN: u32 = 15u;
// Features a group of instances may not use at all (set per dispatch group
// by the host, so the compiler drops what no instance of the group needs).
override HAS_EVAL: bool = true;
override HAS_CUSUM: bool = true;
override HAS_CLASSIFIER: bool = true;
override HAS_DISTURBANCE: bool = true;
// Capacity of the private input and output vectors (the model fixes 9 and 6: src/engine/gpu.rs PREDICTOR_SHAPE).
const MAX_IN: u32 = 9u;
const MAX_OUT: u32 = 6u;
// The classifier's inputs (the six normalised residuals) and scores
// ({no fault, joint 1, joint 2, joint 3}).
const CLS_IN: u32 = 6u;
const CLS_OUT: u32 = 4u;

// Words of one net in the weights buffer: w1, b1, w2, b2, in_mean,
// in_inv_std, out_mean, out_std.
override PRED_WORDS: u32 = HIDDEN * INPUTS + HIDDEN + OUTPUTS * HIDDEN + OUTPUTS + 2u * INPUTS + 2u * OUTPUTS;
override CLS_WORDS: u32 = CLS_HIDDEN * CLS_IN + CLS_HIDDEN + CLS_OUT * CLS_HIDDEN + CLS_OUT + 2u * CLS_IN + 2u * CLS_OUT;
override WEIGHT_WORDS: u32 = PRED_WORDS + CLS_WORDS;

const NO_STEP: u32 = 0xffffffffu;
// FaultKind, Rule, SwitchRule (src/model/faults.rs, detector.rs, controller.rs).
const FAULT_NONE: u32 = 0u;
const FAULT_BIAS: u32 = 1u;
const FAULT_DRIFT: u32 = 2u;
const FAULT_STUCK: u32 = 3u;
const FAULT_NOISE: u32 = 4u;
const FAULT_LOE: u32 = 5u;
const RULE_THRESHOLD: u32 = 0u;
const RULE_CLASSIFIER: u32 = 1u;
const RULE_CUSUM: u32 = 2u;
const SWITCH_DETECTOR: u32 = 0u;
const SWITCH_TRACKING: u32 = 1u;
const SWITCH_EITHER: u32 = 2u;
const SWITCH_ORACLE: u32 = 4u;
// Random-number channels (src/model/rng.rs).
const CH_MEAS_NOISE: u32 = 0u;
const CH_FAULT_NOISE: u32 = 3u;
const CH_IID_RESIDUAL: u32 = 6u;
// True error beyond which an instance has diverged, per joint: rad, rad, m
// (src/model/instance.rs).
const DIVERGENCE_LIMIT = array<f32, 3>(1.0, 1.0, 1.0);

struct Params {
    a1: f32,
    a2: f32,
    m_a: f32,
    m_c: f32,
    beta: f32,
    m33: f32,
    gravity3: f32,
    gravity_nominal: f32,
    friction: array<f32, 3>,
    dist_offset: array<f32, 3>,
    dist_amplitude: array<f32, 3>,
    dist_omega: array<f32, 3>,
    mbar: array<f32, 3>,
    kd: array<f32, 3>,
    k1: array<f32, 3>,
    k2: array<f32, 3>,
    torque_limit: array<f32, 3>,
    alpha: f32,
    inv_phi: f32,
    magnitude: f32,
    onset: f32,
    h: f32,
    lambda: f32,
    cusum_drift: f32,
    cusum_threshold: f32,
    inv_sigma: array<f32, 6>,
    noise_sigma: array<f32, 3>,
    resolution: array<f32, 3>,
    inv_resolution: array<f32, 3>,
    sat: u32,
    switching: u32,
    kind: u32,
    joint_mask: u32,
    onset_step: u32,
    rule: u32,
    arm_step: u32,
    rng_key: u32,
    trajectory: u32,
    parallel: u32,
    window: u32,
    start_at_rest: u32,
    oracle_step: u32,
    iid: u32,
}

struct State {
    dq: array<f32, 3>,
    dqd: array<f32, 3>,
    tau_prev: array<f32, 3>,
    dqm_prev: array<f32, 3>,
    dqm_prev2: array<f32, 3>,
    frozen: array<f32, 3>,
    dpred: array<f32, 6>,
    counts: array<f32, 6>,
    cusum: array<f32, 6>,
    pre_sq: array<f32, 4>,
    post_sq: array<f32, 4>,
    post_max: array<f32, 4>,
    meas_sq: array<f32, 4>,
    tau_sq: array<f32, 3>,
    tau_peak: array<f32, 3>,
    tau_tv: array<f32, 3>,
    pre_n: f32,
    post_n: f32,
    exposure: f32,
    z_sum: array<f32, 6>,
    z_sq: array<f32, 6>,
    z_lag: array<f32, 6>,
    z_prev: array<f32, 6>,
    z_n: f32,
    frozen_step: u32,
    switched: u32,
    alarm_step: u32,
    alarm_joint: u32,
    switch_step: u32,
    diverged_step: u32,
    alive: u32,
    _pad: u32,
}

struct StepRow {
    q_hi: array<f32, 3>,
    q_lo: array<f32, 3>,
    qd: array<f32, 3>,
    qdd: array<f32, 3>,
    vel_corr: array<f32, 3>,
    acc_corr: array<f32, 3>,
    inc: array<f32, 6>,
}

struct Globals {
    seed_lo: u32,
    seed_hi: u32,
    ts: f32,
    steps: u32,
    substeps: u32,
    fine_rows: u32,
    count: u32,
    step_begin: u32,
    step_end: u32,
    // One-pass evaluation: words per instance in `evals` (0: none), the
    // lengths of the h, λ and H lists in `eval_grid`, and the longest h.
    eval_stride: u32,
    eval_h: u32,
    eval_lambda: u32,
    eval_cusum: u32,
    eval_h_max: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> g: Globals;
@group(0) @binding(1) var<storage, read> params: array<Params>;
@group(0) @binding(2) var<storage, read_write> states: array<State>;
@group(0) @binding(3) var<storage, read> step_rows: array<StepRow>;
// (q, q̇, q̈)_ref at every RK4 stage time, 9 floats per row.
// Three vec4s a row (q, q̇, q̈ and three words of padding): three aligned
// 16-byte loads instead of nine scalar ones.
@group(0) @binding(4) var<storage, read> fine: array<vec4<f32>>;
// The predictor's words, then the classifier's.
@group(0) @binding(5) var<storage, read> weights: array<f32>;

// The evaluated settings (docs/MODEL.md §7): h values, then λ, then H, ascending.
@group(0) @binding(6) var<storage, read> eval_grid: array<f32>;
// Per instance `eval_stride` words: the evaluation's memory and each
// setting's first alarm (k · 8 + channel, NO_STEP while quiet); the layout
// is the EV_ offsets below, the same as the host's (gpu.rs).
@group(0) @binding(7) var<storage, read_write> evals: array<u32>;

const EV_ARMED: u32 = 0u;
const EV_HEAD: u32 = 1u;
const EV_REMAINING: u32 = 2u;
// Run lengths of classes 1..3, CUSUM sums per channel, then the ring of |z|
// (6 words per armed step, eval_h_max steps), the alarmed count per h, the alarms.
const EV_COUNTS: u32 = 3u;
const EV_CUSUM: u32 = 6u;
const EV_RING: u32 = 12u;

var<workgroup> wmem: array<f32, WEIGHT_WORDS>;

fn v3(a: array<f32, 3>) -> vec3<f32> {
    return vec3<f32>(a[0], a[1], a[2]);
}

fn a3(v: vec3<f32>) -> array<f32, 3> {
    return array<f32, 3>(v.x, v.y, v.z);
}

fn finite(x: f32) -> bool {
    // By the bits: a compiler may fold x == x away.
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

// ---- Philox4x32-10 (src/model/rng.rs) ----

// mulhilo(a, b): (hi, lo) of the exact 64-bit product a · b, appended to
// this file by src/engine/gpu.rs from mulhilo_int32.wgsl (16-bit halves,
// every adapter) or mulhilo_int64.wgsl (one 64-bit multiply, where the
// adapter has SHADER_INT64).

// Words 0 and 1 of Philox4x32-10 at counter (instance, step, channel, 0).
fn philox(instance: u32, step: u32, channel: u32) -> vec2<u32> {
    var c0 = instance;
    var c1 = step;
    var c2 = channel;
    var c3 = 0u;
    var k0 = g.seed_lo;
    var k1 = g.seed_hi;
    for (var round = 0u; round < 10u; round++) {
        if round > 0u {
            k0 = k0 + 0x9e3779b9u;
            k1 = k1 + 0xbb67ae85u;
        }
        let p0 = mulhilo(0xd2511f53u, c0);
        let p1 = mulhilo(0xcd9e8d57u, c2);
        let n0 = p1.x ^ c1 ^ k0;
        let n2 = p0.x ^ c3 ^ k1;
        c0 = n0;
        c1 = p1.y;
        c2 = n2;
        c3 = p0.y;
    }
    return vec2<u32>(c0, c1);
}

// ---- Polynomial math (src/engine/simd.rs), same coefficients, same order ----

const PIO2_1: f32 = 1.5703125;
const PIO2_2: f32 = 4.837513e-4;
const PIO2_3: f32 = 7.54979e-8;
const TWO_OVER_PI: f32 = 0.63661977236758134308;
const TAU: f32 = 6.28318530717958647693;

// (sin x, cos x).
fn sin_cos(x: f32) -> vec2<f32> {
    let j = round(x * TWO_OVER_PI);
    let r = ((x - j * PIO2_1) - j * PIO2_2) - j * PIO2_3;
    let z = r * r;
    let s = r + r * z * (-1.6666655e-1 + z * (8.332161e-3 + z * -1.9515296e-4));
    let c = 1.0 - 0.5 * z + z * z * (4.1666646e-2 + z * (-1.3887316e-3 + z * 2.4433157e-5));
    let q = i32(j);
    let swap = (q & 1) != 0;
    let a = select(s, c, swap);
    let b = select(c, s, swap);
    let sn = bitcast<f32>(bitcast<u32>(a) ^ (u32(q & 2) << 30u));
    let cs = bitcast<f32>(bitcast<u32>(b) ^ (u32((q + 1) & 2) << 30u));
    return vec2<f32>(sn, cs);
}

fn exp1(x_in: f32) -> f32 {
    let x = clamp(x_in, -87.0, 88.0);
    let n = round(x * 1.44269504088896340736);
    let r = (x - n * 0.6933594) - n * -2.1219444e-4;
    let p = ((((((1.9875691e-4 * r + 1.3981999e-3) * r + 8.333452e-3) * r + 4.1665796e-2) * r
        + 1.6666665e-1)
        * r
        + 5.0000001e-1)
        * r)
        * r
        + r
        + 1.0;
    return p * bitcast<f32>(u32(i32(n) + 127) << 23u);
}

fn tanh1(x: f32) -> f32 {
    let a = abs(x);
    let z = x * x;
    let small = ((((-5.7049887e-3 * z + 2.0639089e-2) * z - 5.3739716e-2) * z + 1.3331442e-1) * z
        - 3.3333282e-1)
        * z
        * x
        + x;
    let big0 = 1.0 - 2.0 / (exp1(2.0 * min(a, 9.0)) + 1.0);
    let big = bitcast<f32>(bitcast<u32>(big0) | (bitcast<u32>(x) & 0x80000000u));
    return select(big, small, a < 0.625);
}

fn ln1(x: f32) -> f32 {
    let bits = bitcast<u32>(x);
    let e0 = i32((bits >> 23u) & 0xffu) - 126;
    let m0 = bitcast<f32>((bits & 0x807fffffu) | 0x3f000000u);
    let low = m0 < 0.70710678118654752440;
    let e = select(e0, e0 - 1, low);
    let m = select(m0 - 1.0, m0 + m0 - 1.0, low);
    let z = m * m;
    let p = ((((((((7.0376836e-2 * m - 1.151461e-1) * m + 1.1676999e-1) * m - 1.2420141e-1) * m
        + 1.4249323e-1)
        * m
        - 1.6668058e-1)
        * m
        + 2.0000714e-1)
        * m
        - 2.4999994e-1)
        * m
        + 3.333333e-1)
        * m
        * z;
    let ef = f32(e);
    let y = p + ef * -2.1219444e-4 - 0.5 * z;
    return m + y + ef * 0.6933594;
}

// A standard normal number: Box–Muller's cosine branch, u = (x + ½) / 2³².
fn normal(instance: u32, step: u32, channel: u32) -> f32 {
    let w = philox(instance, step, channel);
    let scale = 1.0 / 4294967296.0;
    let u1 = (f32(w.x) + 0.5) * scale;
    let u2 = (f32(w.y) + 0.5) * scale;
    let c = sin_cos(TAU * u2).y;
    return sqrt(-2.0 * ln1(u1)) * c;
}

// ---- The MLPs, from workgroup memory ----

// Raw inputs x → de-normalised outputs, for the net at word `base` with
// n_in inputs, n_hid tanh units and n_out outputs. The second layer is
// accumulated while the hidden units are formed, in the same order of
// additions as a layer-by-layer pass.
fn forward(base: u32, n_in: u32, n_hid: u32, n_out: u32, x: array<f32, MAX_IN>) -> array<f32, MAX_OUT> {
    let w1 = base;
    let b1 = w1 + n_hid * n_in;
    let w2 = b1 + n_hid;
    let b2 = w2 + n_out * n_hid;
    let in_mean = b2 + n_out;
    let in_inv_std = in_mean + n_in;
    let out_mean = in_inv_std + n_in;
    let out_std = out_mean + n_out;
    // Loops over inputs and outputs run to the constants MAX_IN and MAX_OUT
    // (guarded by n_in, n_out), so a driver can unroll them and keep xn and
    // acc in registers; the additions are the same, in the same order.
    var xn: array<f32, MAX_IN>;
    for (var i = 0u; i < MAX_IN; i++) {
        if i < n_in {
            xn[i] = (x[i] - wmem[in_mean + i]) * wmem[in_inv_std + i];
        }
    }
    var acc: array<f32, MAX_OUT>;
    for (var o = 0u; o < MAX_OUT; o++) {
        if o < n_out {
            acc[o] = wmem[b2 + o];
        }
    }
    for (var j = 0u; j < n_hid; j++) {
        var a = wmem[b1 + j];
        for (var i = 0u; i < MAX_IN; i++) {
            if i < n_in {
                a = a + xn[i] * wmem[w1 + j * n_in + i];
            }
        }
        let hj = tanh1(a);
        for (var o = 0u; o < MAX_OUT; o++) {
            if o < n_out {
                acc[o] = acc[o] + hj * wmem[w2 + o * n_hid + j];
            }
        }
    }
    var out: array<f32, MAX_OUT>;
    for (var o = 0u; o < MAX_OUT; o++) {
        if o < n_out {
            out[o] = acc[o] * wmem[out_std + o] + wmem[out_mean + o];
        }
    }
    return out;
}

// ---- Plant ----

// |q_ref − q| per joint and |FK(q_ref) − FK(q)| for q = q_ref + d, with
// cos(a + d) − cos a = −2 sin(a + d/2) sin(d/2) and its sine twin.
fn errors(p: Params, q_ref: vec3<f32>, d: vec3<f32>) -> vec4<f32> {
    let d12 = d.x + d.y;
    let sc1m = sin_cos(q_ref.x + d.x * 0.5);
    let sc12m = sin_cos(q_ref.x + q_ref.y + d12 * 0.5);
    let sh1 = sin_cos(d.x * 0.5).x;
    let sh12 = sin_cos(d12 * 0.5).x;
    let dx = (p.a1 * sc1m.x * sh1 + p.a2 * sc12m.x * sh12) * -2.0;
    let dy = (p.a1 * sc1m.y * sh1 + p.a2 * sc12m.y * sh12) * 2.0;
    let dz = d.z;
    return vec4<f32>(abs(d.x), abs(d.y), abs(d.z), sqrt(dx * dx + dy * dy + dz * dz));
}

// q̈ from the equation of motion, in the order of src/engine/lanes.rs.
fn accel(p: Params, q: vec3<f32>, qd: vec3<f32>, tau: vec3<f32>, t: f32, disturbed: bool) -> vec3<f32> {
    let sc2 = sin_cos(q.y);
    let m11 = p.m_a + p.beta * sc2.y * 2.0;
    let m12 = p.m_c + p.beta * sc2.y;
    let m22 = p.m_c;
    let bs2 = p.beta * sc2.x;
    let cor = vec3<f32>(-bs2 * (qd.x * qd.y * 2.0 + qd.y * qd.y), bs2 * qd.x * qd.x, 0.0);  // twin of stages::integrate::coriolis
    let grav = vec3<f32>(0.0, 0.0, p.gravity3);
    var r: vec3<f32>;
    for (var j = 0u; j < 3u; j++) {
        var bias = cor[j] + grav[j] + p.friction[j] * qd[j];
        if disturbed {
            let s = sin_cos(p.dist_omega[j] * t).x;
            bias = bias + (p.dist_offset[j] + p.dist_amplitude[j] * s);
        }
        r[j] = tau[j] - bias;
    }
    // Twin of model::stages::integrate::solve_mass.
    let det = m11 * m22 - m12 * m12;
    return vec3<f32>((m22 * r.x - m12 * r.y) / det, (m11 * r.y - m12 * r.x) / det, r.z / p.m33);
}

fn fine_row(tr: u32, row: u32) -> array<f32, 9> {
    let b = (tr * g.fine_rows + row) * 3u;
    let a = fine[b];
    let c = fine[b + 1u];
    let d = fine[b + 2u];
    return array<f32, 9>(a.x, a.y, a.z, a.w, c.x, c.y, c.z, c.w, d.x);
}

// δq̈ for one RK4 stage, `r` the reference (q, q̇, q̈) at the stage time.
fn deviation_accel(p: Params, r: array<f32, 9>, dq: vec3<f32>, dqd: vec3<f32>, tau: vec3<f32>, time: f32, disturbed: bool) -> vec3<f32> {
    let q = vec3<f32>(r[0] + dq.x, r[1] + dq.y, r[2] + dq.z);
    let qd = vec3<f32>(r[3] + dqd.x, r[4] + dqd.y, r[5] + dqd.z);
    let a = accel(p, q, qd, tau, time, disturbed);
    return vec3<f32>(a.x - r[6], a.y - r[7], a.z - r[8]);
}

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

// Stage 1, errors: the divergence check on the true state at t_k, then the
// true-error windows. False once the instance has stopped.
fn errors_stage(p: Params, l: ptr<function, Live>, k: u32, rq: vec3<f32>) -> bool {
    let err = errors(p, rq, (*l).dq);
    var ok = true;
    for (var j = 0u; j < 3u; j++) {
        ok = ok && finite((*l).dq[j]) && finite((*l).dqd[j]) && err[j] <= DIVERGENCE_LIMIT[j];
    }
    if !ok {
        (*l).s.diverged_step = k;
        (*l).s.alive = 0u;
        return false;
    }
    if k >= p.arm_step && k < p.onset_step {
        (*l).s.pre_n = (*l).s.pre_n + 1.0;
        (*l).pre_sq = (*l).pre_sq + err * err;
    }
    if k >= p.onset_step {
        (*l).s.post_n = (*l).s.post_n + 1.0;
        (*l).post_sq = (*l).post_sq + err * err;
        (*l).post_max = max((*l).post_max, err);
    }
    return true;
}

// (δq_m, δq̇_m) of one step.
struct Measured {
    dqm: vec3<f32>,
    dqdm: vec3<f32>,
}

// Stage 2, measure: δq_m = q_m − q_ref,k with noise and the sensor fault,
// and the backward-difference velocity δq̇_m.
fn measure(p: Params, l: ptr<function, Live>, k: u32, row: StepRow) -> Measured {
    let t = f32(k) * g.ts;
    let noisy = p.noise_sigma[0] != 0.0 || p.noise_sigma[1] != 0.0 || p.noise_sigma[2] != 0.0;
    let fault_on = p.kind != FAULT_NONE && k >= p.onset_step;
    var dqm = (*l).dq;
    for (var j = 0u; j < 3u; j++) {
        if noisy {
            dqm[j] = dqm[j] + p.noise_sigma[j] * normal(p.rng_key, k, CH_MEAS_NOISE + j);
        }
        if fault_on && hits(p, j) {
            if p.kind == FAULT_BIAS {
                dqm[j] = dqm[j] + p.magnitude;
            } else if p.kind == FAULT_DRIFT {
                dqm[j] = dqm[j] + p.magnitude * (t - p.onset);
            } else if p.kind == FAULT_NOISE {
                dqm[j] = dqm[j] + p.magnitude * normal(p.rng_key, k, CH_FAULT_NOISE + j);
            }
        }
        if p.resolution[j] > 0.0 {
            // The encoder's count c = floor(a / r + ½) of a = q_hi + δq_m.
            let count = floor((row.q_hi[j] + dqm[j]) * p.inv_resolution[j] + 0.5);
            dqm[j] = (count * p.resolution[j] - row.q_hi[j]) - row.q_lo[j];
        }
    }
    if fault_on && p.kind == FAULT_STUCK {
        if (*l).s.frozen_step == NO_STEP {
            // Frozen at q_m,k_f−1; with k_f = 0 at the fault-free q_m,0.
            if k == 0u {
                (*l).frozen = dqm;
                (*l).s.frozen_step = 0u;
            } else {
                (*l).frozen = (*l).dqm_prev;
                (*l).s.frozen_step = k - 1u;
            }
        }
        let rf = step_rows[p.trajectory * g.steps + (*l).s.frozen_step];
        for (var j = 0u; j < 3u; j++) {
            if hits(p, j) {
                // q_m = q_m,frozen: relative to this step's reference.
                let shift = (rf.q_hi[j] - row.q_hi[j]) + (rf.q_lo[j] - row.q_lo[j]);
                dqm[j] = (*l).frozen[j] + shift;
            }
        }
    }
    var dqdm = (*l).dqd;
    if k > 0u {
        dqdm = (dqm - (*l).dqm_prev) / g.ts - v3(row.vel_corr);
    }
    return Measured(dqm, dqdm);
}

// Stage 3, decide: the residual r_k and the decision rule on z = r/σ̂_r,
// then the fault-free exposure. Returns the joint the alarm names at this
// step (0: none).
fn decide(p: Params, l: ptr<function, Live>, k: u32, dm: array<f32, 6>, n: u32) -> u32 {
    let armed = k >= 1u && k >= p.arm_step;
    let watching = armed && (*l).s.alarm_step == NO_STEP;
    let evaluating = HAS_EVAL && armed && g.eval_stride != 0u && evals[n * g.eval_stride + EV_REMAINING] != 0u;
    let fault_free_end = select(p.onset_step, NO_STEP, p.kind == FAULT_NONE);
    // The residual's consistency is measured on every armed fault-free step.
    let consistent = armed && k < fault_free_end;
    var fired = 0u;
    if watching || evaluating || consistent {
        var z: array<f32, 6>;
        for (var c = 0u; c < 6u; c++) {
            if p.iid != 0u {
                // The null model: z i.i.d. N(0, 1).
                z[c] = normal(p.rng_key, k, CH_IID_RESIDUAL + c);
            } else {
                z[c] = (dm[c] - (*l).dpred[c]) * p.inv_sigma[c];
            }
        }
        if p.rule == RULE_THRESHOLD && watching {
            // Twins of model::stages::rule::threshold_run and run_fires.
            for (var c = 0u; c < 6u; c++) {
                (*l).counts[c] = select(0.0, (*l).counts[c] + 1.0, abs(z[c]) > p.lambda);
                if fired == 0u && (*l).counts[c] >= p.h {
                    fired = c % 3u + 1u;
                }
            }
        } else if HAS_CUSUM && p.rule == RULE_CUSUM && watching {
            // Twins of model::stages::rule::cusum_sum and cusum_fires.
            for (var c = 0u; c < 6u; c++) {
                (*l).cusum[c] = max((*l).cusum[c] + abs(z[c]) - p.cusum_drift, 0.0);
                if fired == 0u && (*l).cusum[c] > p.cusum_threshold {
                    fired = c % 3u + 1u;
                }
            }
        }
        var picked = 0u;
        if HAS_CLASSIFIER && p.rule == RULE_CLASSIFIER {
            var zin: array<f32, MAX_IN>;
            for (var c = 0u; c < 6u; c++) {
                zin[c] = z[c];
            }
            let scores = forward(PRED_WORDS, CLS_IN, CLS_HIDDEN, CLS_OUT, zin);
            // The best score kept in a scalar: scores[best], indexed at run
            // time, would put the array in local memory.
            var best = 0u;
            var top = scores[0];
            for (var c = 1u; c < CLS_OUT; c++) {
                let s = scores[c];
                if s > top {
                    best = c;
                    top = s;
                }
            }
            // Twins of model::stages::rule::class_run and run_fires.
            for (var c = 1u; c < CLS_OUT && watching; c++) {
                let m = select(0.0, (*l).counts[c] + 1.0, best == c);
                (*l).counts[c] = m;
                if fired == 0u && m >= p.h {
                    fired = c;
                }
            }
            picked = best;
        }
        if evaluating {
            evaluate(p, n, k, z, picked);
        }
        if consistent {
            for (var c = 0u; c < 6u; c++) {
                (*l).s.z_sum[c] = (*l).s.z_sum[c] + z[c];
                (*l).s.z_sq[c] = (*l).s.z_sq[c] + z[c] * z[c];
                if (*l).s.z_n > 0.0 {
                    (*l).s.z_lag[c] = (*l).s.z_lag[c] + z[c] * (*l).s.z_prev[c];
                }
                (*l).s.z_prev[c] = z[c];
            }
            (*l).s.z_n = (*l).s.z_n + 1.0;
        }
    }
    if fired != 0u {
        (*l).s.alarm_step = k;
        (*l).s.alarm_joint = fired;
    }
    if watching && k < fault_free_end {
        (*l).s.exposure = (*l).s.exposure + 1.0;
    }
    return fired;
}

// One-pass evaluation of every listed setting on this step's z (the
// lanes engine's `Evaluator`): the alarmed settings of one h form a prefix
// of the ascending list, so only the first quiet one is tested each time.
fn evaluate(p: Params, n: u32, k: u32, z: array<f32, 6>, picked: u32) {
    let b = n * g.eval_stride;
    let armed = evals[b + EV_ARMED] + 1u;
    evals[b + EV_ARMED] = armed;
    var left = evals[b + EV_REMAINING];
    let prefix = b + EV_RING + 6u * g.eval_h_max;
    let alarms = prefix + max(g.eval_h, 1u);
    if p.rule == RULE_THRESHOLD {
        // Channel c exceeds λ for h steps ⇔ min |z_c| over the last h armed steps > λ.
        let w = g.eval_h_max;
        let head = (evals[b + EV_HEAD] + 1u) % w;
        evals[b + EV_HEAD] = head;
        for (var c = 0u; c < 6u; c++) {
            let a = abs(z[c]);
            // A NaN exceeds nothing.
            evals[b + EV_RING + head * 6u + c] = bitcast<u32>(select(-1.0, a, a >= 0.0));
        }
        var m = array<f32, 6>(3.4e38, 3.4e38, 3.4e38, 3.4e38, 3.4e38, 3.4e38);
        var depth = 0u;
        for (var hi = 0u; hi < g.eval_h; hi++) {
            let h = u32(eval_grid[hi]);
            if h > armed {
                break;
            }
            for (; depth < h; depth++) {
                let row = b + EV_RING + ((head + w - depth) % w) * 6u;
                for (var c = 0u; c < 6u; c++) {
                    m[c] = min(m[c], bitcast<f32>(evals[row + c]));
                }
            }
            var li = evals[prefix + hi];
            for (; li < g.eval_lambda; li++) {
                let lambda = eval_grid[g.eval_h + li];
                var ch = 6u;
                for (var c = 6u; c > 0u; c--) {
                    ch = select(ch, c - 1u, m[c - 1u] > lambda);
                }
                if ch == 6u {
                    break;
                }
                evals[alarms + hi * g.eval_lambda + li] = k * 8u + ch;
                left -= 1u;
            }
            evals[prefix + hi] = li;
        }
    } else if p.rule == RULE_CUSUM {
        var gmax = array<f32, 6>();
        for (var c = 0u; c < 6u; c++) {
            let s = max(bitcast<f32>(evals[b + EV_CUSUM + c]) + abs(z[c]) - p.cusum_drift, 0.0);
            evals[b + EV_CUSUM + c] = bitcast<u32>(s);
            gmax[c] = s;
        }
        var i = evals[prefix];
        for (; i < g.eval_cusum; i++) {
            let big_h = eval_grid[g.eval_h + g.eval_lambda + i];
            var ch = 6u;
            for (var c = 6u; c > 0u; c--) {
                ch = select(ch, c - 1u, gmax[c - 1u] > big_h);
            }
            if ch == 6u {
                break;
            }
            evals[alarms + i] = k * 8u + ch;
            left -= 1u;
        }
        evals[prefix] = i;
    } else {
        var counts: array<u32, 3>;
        for (var c = 1u; c < CLS_OUT; c++) {
            let r = select(0u, evals[b + EV_COUNTS + c - 1u] + 1u, picked == c);
            evals[b + EV_COUNTS + c - 1u] = r;
            counts[c - 1u] = r;
        }
        var i = evals[prefix];
        for (; i < g.eval_h; i++) {
            let h = u32(eval_grid[i]);
            var cls = 0u;
            for (var c = 3u; c > 0u; c--) {
                cls = select(cls, c, counts[c - 1u] >= h);
            }
            if cls == 0u {
                break;
            }
            evals[alarms + i] = k * 8u + cls;
            left -= 1u;
        }
        evals[prefix] = i;
    }
    evals[b + EV_REMAINING] = left;
}

// Stage 4, switch: whether the rule switches to K2 now; latches.
// Twin of model::stages::switch (tracking, SwitchRule::fires).
fn switch_gain(p: Params, l: ptr<function, Live>, k: u32, dqm: vec3<f32>, fired: u32) {
    let tracking = any(abs(dqm) > vec3<f32>(p.alpha));
    let alarm = fired != 0u;
    var switch_now = false;
    if p.switching == SWITCH_DETECTOR {
        switch_now = alarm;
    } else if p.switching == SWITCH_TRACKING {
        switch_now = tracking;
    } else if p.switching == SWITCH_EITHER {
        switch_now = alarm || tracking;
    } else if p.switching == SWITCH_ORACLE {
        switch_now = k >= p.oracle_step;
    }
    if switch_now {
        if (*l).s.switch_step == NO_STEP {
            (*l).s.switch_step = k;
        }
        (*l).s.switched = 1u;
    }
}

// Stage 5, control (Rust twin: model::stages::control, called by
// engine/lanes.rs control): τ_k of the switched TDC (e = −δq_m, ė = −δq̇_m),
// clamped, with the torque and measured-error accumulators.
fn control(p: Params, l: ptr<function, Live>, k: u32, row: StepRow, m: Measured) -> vec3<f32> {
    let ts = g.ts;
    let g_nom = vec3<f32>(0.0, 0.0, p.gravity_nominal);
    let rqdd = v3(row.qdd);
    let acc_corr = v3(row.acc_corr);
    var tau: vec3<f32>;
    for (var j = 0u; j < 3u; j++) {
        let gain = select(p.k1[j], p.k2[j], (*l).s.switched != 0u);
        let e = -m.dqm[j];
        let ed = -m.dqdm[j];
        let sv = ed + p.kd[j] * e;
        let sgn = select(-1.0, 1.0, sv >= 0.0);
        let sat = min(max(sv * p.inv_phi, -1.0), 1.0);
        let sw = select(sgn, sat, p.sat != 0u);
        let desired = rqdd[j] + p.kd[j] * ed + gain * sw;
        var base: f32;
        if k < 2u {
            base = g_nom[j];
        } else {
            let qdd_est = (m.dqm[j] - (*l).dqm_prev[j] * 2.0 + (*l).dqm_prev2[j]) / (ts * ts) + acc_corr[j];
            base = (*l).tau_prev[j] - p.mbar[j] * qdd_est;
        }
        let lim = p.torque_limit[j];
        tau[j] = min(max(base + p.mbar[j] * desired, -lim), lim);
    }
    (*l).tau_sq = (*l).tau_sq + tau * tau;
    (*l).tau_peak = max((*l).tau_peak, abs(tau));
    if k >= 1u {
        (*l).tau_tv = (*l).tau_tv + abs(tau - (*l).tau_prev);
    }
    if k >= p.onset_step {
        let merr = errors(p, v3(row.q_hi), m.dqm);
        (*l).meas_sq = (*l).meas_sq + merr * merr;
    }
    return tau;
}

// Stage 6, predict: the residual generator's (q, q̇) for k + 1, kept
// relative to the reference at k + 1.
fn predict(p: Params, l: ptr<function, Live>, k: u32, row: StepRow, dm: array<f32, 6>, tau: vec3<f32>) {
    var dstate = dm;
    if p.parallel != 0u && k >= 1u && k % p.window != 0u {
        dstate = (*l).dpred;
    }
    let refs6 = array<f32, 6>(row.q_hi[0], row.q_hi[1], row.q_hi[2], row.qd[0], row.qd[1], row.qd[2]);
    var x: array<f32, MAX_IN>;
    for (var i = 0u; i < 6u; i++) {
        x[i] = refs6[i] + dstate[i];
    }
    x[6] = tau.x;
    x[7] = tau.y;
    x[8] = tau.z;
    let y = forward(0u, INPUTS, HIDDEN, OUTPUTS, x);
    for (var c = 0u; c < 6u; c++) {
        if INCREMENT {
            (*l).dpred[c] = dstate[c] + y[c] - row.inc[c];
        } else {
            let below = select(0.0, row.q_lo[c % 3u], c < 3u);
            (*l).dpred[c] = ((y[c] - refs6[c]) - below) - row.inc[c];
        }
    }
}

// Stage 7, integrate: the actuator fault, then RK4 on the deviation over
// [t_k, t_k+1] with the torque held; then the histories move one step.
fn integrate(p: Params, l: ptr<function, Live>, k: u32, dqm: vec3<f32>, tau: vec3<f32>, disturbed: bool) {
    var applied = tau;
    if p.kind == FAULT_LOE && k >= p.onset_step {
        for (var j = 0u; j < 3u; j++) {
            if hits(p, j) {
                applied[j] = tau[j] * (1.0 - p.magnitude);
            }
        }
    }
    let t = f32(k) * g.ts;
    let hstep = g.ts / f32(g.substeps);
    let half = 0.5 * hstep;
    let sixth = hstep / 6.0;
    let tr = p.trajectory;
    // A substep's end row is the next one's start: read once, carried.
    var r0 = fine_row(tr, k * 2u * g.substeps);
    for (var i = 0u; i < g.substeps; i++) {
        let fr = k * 2u * g.substeps + 2u * i;
        let r1 = fine_row(tr, fr + 1u);
        let r2 = fine_row(tr, fr + 2u);
        // Twin of model::stages::integrate::rk4 (node 0 r0, 1 r1, 2 r2).
        let t0 = t + f32(i) * hstep;
        let q = (*l).dq;
        let qd = (*l).dqd;
        let k1 = deviation_accel(p, r0, q, qd, applied, t0, disturbed);
        let q2 = q + qd * half;
        let qd2 = qd + k1 * half;
        let k2 = deviation_accel(p, r1, q2, qd2, applied, t0 + half, disturbed);
        let q3 = q + qd2 * half;
        let qd3 = qd + k2 * half;
        let k3 = deviation_accel(p, r1, q3, qd3, applied, t0 + half, disturbed);
        let q4 = q + qd3 * hstep;
        let qd4 = qd + k3 * hstep;
        let k4 = deviation_accel(p, r2, q4, qd4, applied, t0 + hstep, disturbed);
        (*l).dq = q + (qd + qd2 * 2.0 + qd3 * 2.0 + qd4) * sixth;
        (*l).dqd = qd + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * sixth;
        r0 = r2;
    }
    (*l).tau_prev = tau;
    // Each δq_m stays relative to its own step's reference; the
    // corrections vel_corr and acc_corr carry the reference's differences.
    (*l).dqm_prev2 = (*l).dqm_prev;
    (*l).dqm_prev = dqm;
}

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    for (var i = lid; i < WEIGHT_WORDS; i += WORKGROUP) {
        wmem[i] = weights[i];
    }
    workgroupBarrier();
    let n = gid.x;
    if n >= g.count {
        return;
    }
    let p = params[n];
    let row0 = p.trajectory * g.steps;
    var start: State;
    if g.step_begin == 0u {
        start = initial(p, v3(step_rows[row0].qd));
    } else {
        start = states[n];
    }
    if start.alive == 0u {
        states[n] = start;
        return;
    }
    var l = load(start);
    var disturbed = false;
    for (var j = 0u; j < 3u && HAS_DISTURBANCE; j++) {
        disturbed = disturbed || p.dist_amplitude[j] != 0.0 || p.dist_offset[j] != 0.0;
    }
    let end = min(g.step_end, g.steps);
    for (var k = g.step_begin; k < end; k++) {
        let row = step_rows[row0 + k];
        if !errors_stage(p, &l, k, v3(row.q_hi)) {
            break;
        }
        let m = measure(p, &l, k, row);
        let dm = array<f32, 6>(m.dqm.x, m.dqm.y, m.dqm.z, m.dqdm.x, m.dqdm.y, m.dqdm.z);
        let fired = decide(p, &l, k, dm, n);
        switch_gain(p, &l, k, m.dqm, fired);
        let tau = control(p, &l, k, row, m);
        predict(p, &l, k, row, dm, tau);
        integrate(p, &l, k, m.dqm, tau, disturbed);
    }
    states[n] = store(l);
}
