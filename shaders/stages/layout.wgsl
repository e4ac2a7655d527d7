// shaders/stages/layout.wgsl (joined in order by gpu::shader_source).
// Rust twin: src/engine/layout.rs (Params32, State32, StepRow32, Globals32,
// field for field) and the EV_* offsets of src/engine/gpu.rs, both held by
// tests/gpu.rs.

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

