//! An independent f64 implementation of the closed loop of docs/MODEL.md
//! (plant, sensor, faults, switched TDC, MLP residual generator, threshold
//! rule, outcome columns), written from the document alone, against the
//! crate's f64 reference engine (§13: every column within 1e-6, alarms and
//! switches identical) and its f32 engine (§13's looser rule).
//!
//! From the crate it takes only the inputs: the parsed study's instances
//! (their parameters and drawn values, which it re-draws itself and checks),
//! the reference rows and the net's weights.

use std::f64::consts::TAU;

use nalgebra::Vector3;
use scara_mc::engine::Engine;
use scara_mc::model::controller::{Law, SwitchRule};
use scara_mc::model::detector::Rule;
use scara_mc::model::faults::FaultKind;
use scara_mc::model::instance::{Instance, Outcome};
use scara_mc::model::mlp::{Mlp, Target};
use scara_mc::model::trajectory::JointRef;
use scara_mc::study::Study;

use crate::repo;
use crate::support::rel;

/// A non-default arm on a 5 ms clock, every fault type under both laws, and
/// cases for the other switching rules, disturbances, a torque limit, a
/// start at rest, an encoder, a waypoint path and a drawn arm, noise and
/// gains. The net was trained on the default arm at 10 ms, so its fault-free
/// z has an RMS near 10 here: λ = 5 false-alarms (and switches) at arming,
/// λ = 40 lets the faults be detected first. Magnitudes: bias in rad or m,
/// drift in rad/s or m/s, noise as a standard deviation in rad or m, loss of
/// effectiveness as the fraction γ (MODEL.md §4).
const STUDY: &str = r#"
[study]
seed = 99
replicates = 4
episode = 3.0
control_period = 0.005
common_random_numbers = false
[plant]
link_lengths = [0.9, 0.75]
com_distances = [0.4, 0.35]
masses = [0.7, 0.4, 0.15]
inertias = [0.03, 0.025, 0.04]
gravity = 9.78
payload = { uniform = [0.0, 0.03] }
friction = [0.02, 0.02, 0.1]
[trajectory]
radius = 0.2
center = [0.9, 0.5, 0.4]
[noise]
sigma = 1e-5
[residual]
weights = "builtin:increment"
[detector]
rule = "threshold"
h = 3
lambda = 5.0
[fault]
joints = { one_of = [1, 2, 3] }
onset = { uniform = [1.0, 2.0] }

[[case]]
name = "none"
fault.type = "none"
[[case]]
name = "bias"
fault.type = "bias"
fault.magnitude = 0.005
[[case]]
name = "drift"
fault.type = "drift"
fault.magnitude = { uniform = [0.005, 0.02] }
[[case]]
name = "stuck"
fault.type = "stuck"
[[case]]
name = "noise"
fault.type = "noise"
fault.magnitude = 0.002
[[case]]
name = "loe"
fault.type = "loss_of_effectiveness"
fault.magnitude = 0.5
[[case]]
name = "either"
fault.type = "bias"
fault.magnitude = { uniform = [0.001, 0.01] }
controller.switching = "either"
controller.alpha = 0.004
controller.torque_limit = [0.6, 0.4, 2.5]
plant.disturbance_offset = [0.01, 0.0, 0.02]
plant.disturbance_amplitude = [0.02, 0.01, 0.0]
plant.disturbance_freq = [0.5, 1.0, 0.0]
[[case]]
name = "oracle"
fault.type = "drift"
fault.magnitude = 0.01
controller.switching = "oracle"
controller.oracle_delay = 0.1
[[case]]
name = "tracking"
fault.type = "stuck"
controller.switching = "tracking"
controller.alpha = 0.003
trajectory.start = "rest"
[[case]]
name = "never"
fault.type = "noise"
fault.magnitude = 0.001
detector.h = 2
controller.switching = "never"
[[case]]
name = "encoder"
fault.type = "drift"
fault.magnitude = 0.01
noise.resolution = [1e-4, 1e-4, 1e-5]
[[case]]
name = "waypoints"
fault.type = "bias"
fault.magnitude = 0.005
trajectory.kind = "waypoints"
trajectory.waypoints = [[1.1, 0.4, 0.3], [0.6, 0.9, 0.2], [1.2, -0.3, 0.4]]
trajectory.segment_time = 0.7
trajectory.dwell = 0.3
[[case]]
name = "drawn"
fault.type = "loss_of_effectiveness"
fault.magnitude = { uniform = [0.3, 0.7] }
plant.link_lengths = [{ uniform = [0.88, 0.92] }, 0.75]
plant.masses = [{ uniform = [0.6, 0.8] }, 0.4, { uniform = [0.12, 0.18] }]
plant.inertias = [0.03, { log_uniform = [0.02, 0.03] }, 0.04]
plant.gravity = { one_of = [9.78, 9.81] }
plant.friction = { uniform = [0.0, 0.05] }
noise.sigma = [{ log_uniform = [5e-6, 2e-5] }, 1e-5, 1e-5]
controller.kd = { uniform = [1.5, 2.3] }
controller.k2 = [{ one_of = [5.0, 7.0] }, 6.1, 6.1]
controller.phi = { uniform = [0.04, 0.06] }

[sweep]
controller.law = ["sign", "sat"]
detector.lambda = [5.0, 40.0]
"#;

/// A drawable field of §9.3's setup-channel table (0-based element).
#[derive(Clone, Copy, Debug)]
enum Field {
    LinkLength(u32),
    Mass(u32),
    Inertia(u32),
    Gravity,
    Friction(u32),
    Sigma(u32),
    Kd(u32),
    K2(u32),
    Phi,
}

impl Field {
    /// Its setup channel (§9.3).
    fn channel(self) -> u32 {
        match self {
            Field::LinkLength(i) => 4 + i,
            Field::Mass(i) => 8 + i,
            Field::Inertia(i) => 11 + i,
            Field::Gravity => 14,
            Field::Friction(j) => 15 + j,
            Field::Sigma(j) => 18 + j,
            Field::Kd(j) => 24 + j,
            Field::K2(j) => 30 + j,
            Field::Phi => 33,
        }
    }

    /// The instance's value of the field.
    fn of(self, inst: &Instance) -> f64 {
        let p = &inst.plant;
        match self {
            Field::LinkLength(i) => [p.a1, p.a2][i as usize],
            Field::Mass(i) => [p.m1, p.m2, p.m3][i as usize],
            Field::Inertia(i) => [p.i1, p.i2, p.i3][i as usize],
            Field::Gravity => p.gravity,
            Field::Friction(j) => p.friction[j as usize],
            Field::Sigma(j) => inst.noise_sigma[j as usize],
            Field::Kd(j) => inst.gains.kd[j as usize],
            Field::K2(j) => inst.gains.k2[j as usize],
            Field::Phi => inst.gains.phi,
        }
    }
}

/// What a case sets that the instances do not carry as such: the
/// magnitude's distribution (§9.5), the oracle delay d (§5), the encoder's
/// resolution (§2) and the drawn fields (§9.5).
struct CaseSpec {
    magnitude: Draw,
    oracle_delay: f64,
    resolution: [f64; 3],
    drawn: Vec<(Field, Draw)>,
}

/// The [`CaseSpec`] of each case of [`STUDY`].
fn case_spec(case: &str) -> CaseSpec {
    let magnitude = match case {
        "drift" => Draw::Uniform(0.005, 0.02),
        "either" => Draw::Uniform(0.001, 0.01),
        "drawn" => Draw::Uniform(0.3, 0.7),
        "bias" | "waypoints" => Draw::Fixed(0.005),
        "noise" => Draw::Fixed(0.002),
        "never" => Draw::Fixed(0.001),
        "loe" => Draw::Fixed(0.5),
        "oracle" | "encoder" => Draw::Fixed(0.01),
        _ => Draw::Fixed(0.0),
    };
    let oracle_delay = if case == "oracle" { 0.1 } else { 0.0 };
    let resolution = if case == "encoder" { [1e-4, 1e-4, 1e-5] } else { [0.0; 3] };
    let drawn = if case == "drawn" {
        let mut d = vec![
            (Field::LinkLength(0), Draw::Uniform(0.88, 0.92)),
            (Field::Mass(0), Draw::Uniform(0.6, 0.8)),
            (Field::Mass(2), Draw::Uniform(0.12, 0.18)),
            (Field::Inertia(1), Draw::LogUniform(0.02, 0.03)),
            (Field::Gravity, Draw::OneOf(&[9.78, 9.81])),
            (Field::Sigma(0), Draw::LogUniform(5e-6, 2e-5)),
            (Field::K2(0), Draw::OneOf(&[5.0, 7.0])),
            (Field::Phi, Draw::Uniform(0.04, 0.06)),
        ];
        for j in 0..3 {
            d.push((Field::Friction(j), Draw::Uniform(0.0, 0.05)));
            d.push((Field::Kd(j), Draw::Uniform(1.5, 2.3)));
        }
        d
    } else {
        Vec::new()
    };
    CaseSpec { magnitude, oracle_delay, resolution, drawn }
}

/// The study's t_arm (the default, §7.1), onset and payload ranges and
/// faulty-joint list, as [`STUDY`] gives them.
const T_ARM: f64 = 0.5;
const ONSET: (f64, f64) = (1.0, 2.0);
const PAYLOAD: (f64, f64) = (0.0, 0.03);
const JOINTS: [u32; 3] = [1, 2, 3];

// ---------------------------------------------------------------- §9 random numbers

/// Philox4x32-10 of counter `c` under key `k` (§9.1).
fn philox(mut c: [u32; 4], k: [u32; 2]) -> [u32; 4] {
    const M0: u64 = 0xD251_1F53;
    const M1: u64 = 0xCD9E_8D57;
    let (mut k0, mut k1) = (k[0], k[1]);
    for r in 0..10 {
        if r > 0 {
            k0 = k0.wrapping_add(0x9E37_79B9);
            k1 = k1.wrapping_add(0xBB67_AE85);
        }
        let p0 = M0 * c[0] as u64;
        let p1 = M1 * c[2] as u64;
        let (hi0, lo0) = ((p0 >> 32) as u32, p0 as u32);
        let (hi1, lo1) = ((p1 >> 32) as u32, p1 as u32);
        c = [hi1 ^ c[1] ^ k0, lo1, hi0 ^ c[3] ^ k1, lo0];
    }
    c
}

/// The words of the simulation stream at (seed, rng key, step, channel) (§9.1).
fn words(seed: u64, key: u32, step: u32, channel: u32) -> [u32; 4] {
    philox([key, step, channel, 0], [seed as u32, (seed >> 32) as u32])
}

/// u(x) = (x + 0.5) / 2³² (§9.2).
fn unit(x: u32) -> f64 {
    (x as f64 + 0.5) / 4_294_967_296.0
}

/// The uniform number: u(word 0) (§9.2).
fn uniform(seed: u64, key: u32, step: u32, channel: u32) -> f64 {
    unit(words(seed, key, step, channel)[0])
}

/// The normal number, Box–Muller's cosine branch (§9.2).
fn normal(seed: u64, key: u32, step: u32, channel: u32) -> f64 {
    let w = words(seed, key, step, channel);
    (-2.0 * unit(w[0]).ln()).sqrt() * (TAU * unit(w[1])).cos()
}

/// The step of the per-instance (setup) draws (§9.3).
const SETUP: u32 = 0xFFFF_FFFF;

/// A per-instance value as a study gives it (§9.5).
#[derive(Clone, Copy)]
enum Draw {
    Fixed(f64),
    Uniform(f64, f64),
    LogUniform(f64, f64),
    OneOf(&'static [f64]),
}

impl Draw {
    /// The value of §9.5 from the uniform `u`.
    fn value(self, u: f64) -> f64 {
        match self {
            Draw::Fixed(v) => v,
            Draw::Uniform(a, b) => a + (b - a) * u,
            Draw::LogUniform(a, b) => (a.ln() + (b.ln() - a.ln()) * u).exp(),
            Draw::OneOf(items) => one_of(items, u),
        }
    }

    /// The nominal value the controller's model and the reference keep (§1.1).
    fn nominal(self) -> f64 {
        match self {
            Draw::Fixed(v) => v,
            Draw::Uniform(a, b) => (a + b) / 2.0,
            Draw::LogUniform(a, b) => (a * b).sqrt(),
            Draw::OneOf(items) => {
                let lo = items.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = items.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (lo + hi) / 2.0
            }
        }
    }
}

/// `{ one_of = [...] }` with the uniform `u` (§9.5).
fn one_of<T: Copy>(items: &[T], u: f64) -> T {
    let n = items.len();
    items[((u * n as f64).floor() as usize).min(n - 1)]
}

// ---------------------------------------------------------------- §4 time grid

/// k(t): the first k with k·t_s ≥ t (§4).
fn step_at(t: f64, ts: f64) -> u32 {
    if t <= 0.0 {
        return 0;
    }
    let mut k = (t / ts).floor().max(0.0) as u64;
    while k > 0 && (k - 1) as f64 * ts >= t {
        k -= 1;
    }
    while (k as f64) * ts < t {
        k += 1;
    }
    k as u32
}

// ---------------------------------------------------------------- §1 plant

/// The arm's parameters with the payload added to m3 (§1.1).
struct Arm {
    a1: f64,
    a2: f64,
    lc1: f64,
    lc2: f64,
    m1: f64,
    m2: f64,
    /// m3' = m3 + Δm3.
    m3: f64,
    i: [f64; 3],
    g: f64,
    fv: [f64; 3],
    d_off: [f64; 3],
    d_amp: [f64; 3],
    d_freq: [f64; 3],
}

impl Arm {
    /// Forward dynamics q̈ = M(q)⁻¹ (τ_a − c − G − f − d(t)) (§1.2).
    fn accel(&self, t: f64, q: &[f64; 3], qd: &[f64; 3], tau: &[f64; 3]) -> [f64; 3] {
        let (a1, a2, lc1, lc2, m1, m2, m3) = (self.a1, self.a2, self.lc1, self.lc2, self.m1, self.m2, self.m3);
        let [i1, i2, i3] = self.i;
        let (s2, c2) = (q[1].sin(), q[1].cos());
        let beta = a1 * (m2 * lc2 + m3 * a2);
        let m11 = i1
            + i2
            + i3
            + m1 * lc1 * lc1
            + m2 * (a1 * a1 + lc2 * lc2 + 2.0 * a1 * lc2 * c2)
            + m3 * (a1 * a1 + a2 * a2 + 2.0 * a1 * a2 * c2);
        let m12 = i2 + i3 + m2 * (lc2 * lc2 + a1 * lc2 * c2) + m3 * (a2 * a2 + a1 * a2 * c2);
        let m22 = i2 + i3 + m2 * lc2 * lc2 + m3 * a2 * a2;
        let m33 = m3;
        let cor = [-beta * s2 * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]), beta * s2 * qd[0] * qd[0], 0.0];
        let grav = [0.0, 0.0, m3 * self.g];
        let b: [f64; 3] = std::array::from_fn(|j| {
            let fric = self.fv[j] * qd[j];
            let dist = self.d_off[j] + self.d_amp[j] * (TAU * self.d_freq[j] * t).sin();
            tau[j] - (((cor[j] + grav[j]) + fric) + dist)
        });
        let det = m11 * m22 - m12 * m12;
        [(m22 * b[0] - m12 * b[1]) / det, (m11 * b[1] - m12 * b[0]) / det, b[2] / m33]
    }

    /// One control period of S classical RK4 steps with τ_a held (§1.3).
    fn integrate(&self, tk: f64, ts: f64, substeps: u32, q: &mut [f64; 3], qd: &mut [f64; 3], tau: &[f64; 3]) {
        let h = ts / substeps as f64;
        let add = |x: &[f64; 3], y: &[f64; 3], s: f64| -> [f64; 3] { std::array::from_fn(|j| x[j] + y[j] * s) };
        for i in 0..substeps {
            let t0 = tk + i as f64 * h;
            let a1 = self.accel(t0, q, qd, tau);
            let (q2, qd2) = (add(q, qd, h / 2.0), add(qd, &a1, h / 2.0));
            let a2 = self.accel(t0 + h / 2.0, &q2, &qd2, tau);
            let (q3, qd3) = (add(q, &qd2, h / 2.0), add(qd, &a2, h / 2.0));
            let a3 = self.accel(t0 + h / 2.0, &q3, &qd3, tau);
            let (q4, qd4) = (add(q, &qd3, h), add(qd, &a3, h));
            let a4 = self.accel(t0 + h, &q4, &qd4, tau);
            for j in 0..3 {
                q[j] += (qd[j] + 2.0 * qd2[j] + 2.0 * qd3[j] + qd4[j]) * (h / 6.0);
                qd[j] += (a1[j] + 2.0 * a2[j] + 2.0 * a3[j] + a4[j]) * (h / 6.0);
            }
        }
    }

    /// FK(q) on this arm's links (§3.2).
    fn fk(&self, q: &[f64; 3]) -> [f64; 3] {
        [
            self.a1 * q[0].cos() + self.a2 * (q[0] + q[1]).cos(),
            self.a1 * q[0].sin() + self.a2 * (q[0] + q[1]).sin(),
            q[2],
        ]
    }

    /// The four errors of a window: |q_ref,j − q_j| and ‖FK(q_ref) − FK(q)‖,
    /// both FK on this arm's own links (§8 stage 1, §10.3).
    fn errors(&self, row: &JointRef, q: &[f64; 3]) -> [f64; 4] {
        let (p_ref, p) = (self.fk(&row.q.into()), self.fk(q));
        let d: [f64; 3] = std::array::from_fn(|j| p_ref[j] - p[j]);
        [
            (row.q[0] - q[0]).abs(),
            (row.q[1] - q[1]).abs(),
            (row.q[2] - q[2]).abs(),
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt(),
        ]
    }
}

// ---------------------------------------------------------------- §6.1 the net

/// The perceptron's forward pass, x → y (§6.1).
fn forward(net: &Mlp, x: &[f64]) -> Vec<f64> {
    let xn: Vec<f64> = (0..net.inputs).map(|i| (x[i] - net.in_mean[i]) / net.in_std[i]).collect();
    let hidden: Vec<f64> = (0..net.hidden)
        .map(|j| {
            let mut a = net.b1[j];
            for i in 0..net.inputs {
                a += net.w1[j * net.inputs + i] * xn[i];
            }
            a.tanh()
        })
        .collect();
    (0..net.outputs)
        .map(|o| {
            let mut s = net.b2[o];
            for j in 0..net.hidden {
                s += net.w2[o * net.hidden + j] * hidden[j];
            }
            s * net.out_std[o] + net.out_mean[o]
        })
        .collect()
}

// ---------------------------------------------------------------- §10 outcomes

/// Running sums of one error window (§10.1).
#[derive(Default)]
struct Win {
    n: u32,
    sq: [f64; 4],
    max: [f64; 4],
}

impl Win {
    fn add(&mut self, e: &[f64; 4]) {
        self.n += 1;
        for i in 0..4 {
            self.sq[i] += e[i] * e[i];
            self.max[i] = self.max[i].max(e[i]);
        }
    }

    /// RMS over the window, null without steps (§10.1).
    fn rms(&self) -> [Option<f64>; 4] {
        std::array::from_fn(|i| (self.n > 0).then(|| (self.sq[i] / self.n as f64).sqrt()))
    }

    /// The largest error over the window, null without steps.
    fn peak(&self) -> [Option<f64>; 4] {
        std::array::from_fn(|i| (self.n > 0).then_some(self.max[i]))
    }
}

/// The per-instance columns of §10.3 this implementation computes.
#[derive(Debug, Default)]
struct Columns {
    alarm_step: Option<u32>,
    isolated_joint: Option<u32>,
    false_alarm: bool,
    detected: bool,
    detection_delay: Option<f64>,
    isolation_correct: Option<bool>,
    switch_step: Option<u32>,
    rms_err_pre: [Option<f64>; 4],
    rms_err_post: [Option<f64>; 4],
    max_err_post: [Option<f64>; 4],
    rms_meas_err_post: [Option<f64>; 4],
    tau_rms: [Option<f64>; 3],
    tau_peak: [Option<f64>; 3],
    tau_tv: [Option<f64>; 3],
    diverged_step: Option<u32>,
    fault_free_exposure: f64,
    z_steps: u32,
    z_rms: [Option<f64>; 6],
    z_lag1: [Option<f64>; 6],
}

// ---------------------------------------------------------------- §8 the closed loop

/// Everything one run needs, taken from the instance and re-derived where
/// MODEL.md defines the derivation (draws §9.5, steps §4, §5, §7.1).
struct Setup<'a> {
    arm: Arm,
    kind: FaultKind,
    faulty: [bool; 3],
    magnitude: f64,
    onset: f64,
    k_f: u32,
    k_arm: u32,
    k_oracle: Option<u32>,
    sigma: [f64; 3],
    key: u32,
    rows: &'a [JointRef],
    net: &'a Mlp,
    increment: bool,
    sigma_r: [f64; 6],
    h: u32,
    lambda: f64,
    mbar: [f64; 3],
    kd: [f64; 3],
    k1: [f64; 3],
    k2: [f64; 3],
    limit: [f64; 3],
    alpha: f64,
    phi: f64,
    sat: bool,
    switching: SwitchRule,
    g_nominal: [f64; 3],
    resolution: [f64; 3],
    start_at_rest: bool,
}

/// The instance's inputs, with its drawn values drawn again (§9.5) and its
/// steps computed again (§4), each held to the instance's own value.
fn setup<'a>(study: &'a Study, inst: &Instance) -> Setup<'a> {
    let ctx = &study.context;
    let (seed, ts, r) = (ctx.seed, ctx.ts, study.replicates);
    // §9.1/§9.4: independent cells, so the key is the global index.
    let index = inst.cell * r + inst.replicate;
    assert_eq!(inst.index, index);
    assert_eq!(inst.rng_key, index, "common_random_numbers = false keys by the index");
    let case = study.cells[inst.cell as usize].case.clone();
    let spec = case_spec(&case);
    let u = |channel| uniform(seed, index, SETUP, channel);
    let onset = Draw::Uniform(ONSET.0, ONSET.1).value(u(1));
    let joint = one_of(&JOINTS, u(2));
    let payload = Draw::Uniform(PAYLOAD.0, PAYLOAD.1).value(u(3));
    let magnitude = spec.magnitude.value(u(0));
    let p = &inst.plant;
    assert_eq!(p.payload, payload, "payload draw of {index}");
    assert_eq!(inst.fault.onset, onset, "onset draw of {index}");
    if inst.fault.kind != FaultKind::None {
        assert_eq!(inst.fault.magnitude, magnitude, "magnitude draw of {index}");
        assert_eq!(inst.fault.joint_mask, 1 << (joint - 1), "joint draw of {index}");
    }
    let k_f = step_at(onset, ts);
    assert_eq!(inst.fault.onset_step, k_f);
    let k_arm = step_at(T_ARM, ts);
    assert_eq!(inst.detector.arm_step, k_arm);
    let k_oracle = (inst.fault.kind != FaultKind::None).then(|| step_at(onset + spec.oracle_delay, ts));
    if inst.gains.switching == SwitchRule::Oracle {
        assert_eq!(inst.gains.oracle_step, k_oracle);
    }
    assert_eq!(inst.detector.rule, Rule::Threshold);
    let pred = &ctx.predictors[inst.predictor as usize];
    assert_eq!(inst.detector.sigma_r, pred.sigma_r, "series-parallel cells use the stored σ̂_r (§6.3)");
    let g = &inst.gains;
    // §9.5: every drawn field on its own setup channel; §1.1: the controller's
    // m3,nom and g_nom and the reference's a1, a2 are the nominal values
    // (never the payload).
    for &(field, draw) in &spec.drawn {
        assert_eq!(field.of(inst), draw.value(u(field.channel())), "{field:?} of {index}");
    }
    let nominal = |field: Field, fixed: f64| {
        spec.drawn.iter().find(|(f, _)| f.channel() == field.channel()).map_or(fixed, |(_, d)| d.nominal())
    };
    let m3_nominal = nominal(Field::Mass(2), p.m3);
    let g_nominal = nominal(Field::Gravity, p.gravity);
    assert_eq!((g.m3_nominal, g.g_nominal), (m3_nominal, g_nominal));
    let reference = &ctx.references[inst.trajectory as usize];
    assert_eq!(
        (reference.a1, reference.a2),
        (nominal(Field::LinkLength(0), p.a1), nominal(Field::LinkLength(1), p.a2))
    );
    assert_eq!(inst.resolution, spec.resolution);
    Setup {
        arm: Arm {
            a1: p.a1,
            a2: p.a2,
            lc1: p.lc1,
            lc2: p.lc2,
            m1: p.m1,
            m2: p.m2,
            m3: p.m3 + payload,
            i: [p.i1, p.i2, p.i3],
            g: p.gravity,
            fv: p.friction,
            d_off: p.dist_offset,
            d_amp: p.dist_amplitude,
            d_freq: p.dist_freq,
        },
        kind: inst.fault.kind,
        faulty: [joint == 1, joint == 2, joint == 3],
        magnitude,
        onset,
        k_f,
        k_arm,
        k_oracle,
        sigma: inst.noise_sigma,
        key: index,
        rows: &reference.rows,
        net: &pred.net,
        increment: pred.target == Target::Increment,
        sigma_r: pred.sigma_r,
        h: inst.detector.h,
        lambda: inst.detector.lambda,
        mbar: g.mbar,
        kd: g.kd,
        k1: g.k1,
        k2: g.k2,
        limit: g.torque_limit,
        alpha: g.alpha,
        phi: g.phi,
        sat: g.law == Law::Sat,
        switching: g.switching,
        g_nominal: [0.0, 0.0, m3_nominal * g_nominal],
        resolution: spec.resolution,
        start_at_rest: inst.start_at_rest,
    }
}

/// One episode through the seven stages of §8, k = 0 … K−1, and the
/// outcome columns of §10.
fn simulate(s: &Setup, seed: u64, ts: f64, steps: u32, substeps: u32) -> Columns {
    let arm = &s.arm;
    let faulty_kind = s.kind != FaultKind::None;
    // §3.5: the initial state.
    let mut q: [f64; 3] = s.rows[0].q.into();
    let mut qd: [f64; 3] = if s.start_at_rest { [0.0; 3] } else { s.rows[0].qd.into() };
    let qd0 = qd;
    let (mut pre, mut post, mut meas_post) = (Win::default(), Win::default(), Win::default());
    let (mut tau_sq, mut tau_peak, mut tau_tv) = ([0.0; 3], [0.0f64; 3], [0.0; 3]);
    let mut out = Columns::default();
    // Histories: q_m,k−1, q_m,k−2, τ_k−1, p_k−1, the frozen stuck vector.
    let (mut qm1, mut qm2) = ([0.0; 3], [0.0; 3]);
    let mut tau_prev = [0.0; 3];
    let mut p_prev = [0.0; 6];
    let mut frozen: Option<[f64; 3]> = None;
    let mut counts = [0u32; 6];
    let mut alarm: Option<(u32, u32)> = None;
    let mut switched = false;
    let mut exposure = 0u32;
    let (mut zn, mut zsum, mut zsq, mut zlag, mut zprev) = (0u32, [0.0; 6], [0.0; 6], [0.0; 6], [0.0; 6]);
    for k in 0..steps {
        let t = k as f64 * ts;
        let row = &s.rows[k as usize];
        let active = faulty_kind && k >= s.k_f;
        // 1. Errors: divergence check and the true-error windows.
        let err = arm.errors(row, &q);
        let finite = q.iter().chain(qd.iter()).all(|x| x.is_finite());
        if !finite || !(0..3).all(|j| err[j] <= 1.0) {
            out.diverged_step = Some(k);
            break;
        }
        if k >= s.k_arm && k < s.k_f {
            pre.add(&err);
        }
        if k >= s.k_f {
            post.add(&err);
        }
        // 2. Measure (§2, §4): noise, the fault's term, the encoder's count;
        // a stuck sensor then overwrites the value with the reading it froze.
        let mut qm: [f64; 3] = std::array::from_fn(|j| {
            let noise = if s.sigma[j] > 0.0 { s.sigma[j] * normal(seed, s.key, k, j as u32) } else { 0.0 };
            q[j] + noise
        });
        if active {
            for j in (0..3).filter(|&j| s.faulty[j]) {
                match s.kind {
                    FaultKind::Bias => qm[j] += s.magnitude,
                    FaultKind::Drift => qm[j] += s.magnitude * (t - s.onset),
                    FaultKind::Noise => qm[j] += s.magnitude * normal(seed, s.key, k, 3 + j as u32),
                    _ => {}
                }
            }
        }
        for j in 0..3 {
            let r = s.resolution[j];
            if r > 0.0 {
                qm[j] = r * (qm[j] / r + 0.5).floor();
            }
        }
        if active && s.kind == FaultKind::Stuck {
            let f = *frozen.get_or_insert(if k == 0 { qm } else { qm1 });
            for j in (0..3).filter(|&j| s.faulty[j]) {
                qm[j] = f[j];
            }
        }
        let qdm: [f64; 3] = if k == 0 { qd0 } else { std::array::from_fn(|j| (qm[j] - qm1[j]) / ts) };
        let m = [qm[0], qm[1], qm[2], qdm[0], qdm[1], qdm[2]];
        // 3. Decide (§6.1, §7.1, §7.2): residual, rule, exposure, consistency.
        let mut fired = false;
        if k >= 1 {
            let z: [f64; 6] = std::array::from_fn(|c| (m[c] - p_prev[c]) / s.sigma_r[c]);
            let armed = k >= s.k_arm;
            let before_onset = !faulty_kind || k < s.k_f;
            if armed && alarm.is_none() {
                for c in 0..6 {
                    counts[c] = if z[c].abs() > s.lambda { counts[c] + 1 } else { 0 };
                }
                if let Some(c) = (0..6).find(|&c| counts[c] >= s.h) {
                    alarm = Some((k, (c % 3) as u32 + 1));
                    fired = true;
                }
            }
            if armed && before_onset {
                // The alarm step itself counts; steps after a latched alarm do not.
                if alarm.is_none() || fired {
                    exposure += 1;
                }
                for c in 0..6 {
                    if zn > 0 {
                        zlag[c] += z[c] * zprev[c];
                    }
                    zsum[c] += z[c];
                    zsq[c] += z[c] * z[c];
                }
                zprev = z;
                zn += 1;
            }
        }
        // 4. Switch (§5).
        let e: [f64; 3] = std::array::from_fn(|j| row.q[j] - qm[j]);
        let tracking = (0..3).any(|j| e[j].abs() > s.alpha);
        let switch_now = match s.switching {
            SwitchRule::Detector => fired,
            SwitchRule::Tracking => tracking,
            SwitchRule::Either => fired || tracking,
            SwitchRule::Never => false,
            SwitchRule::Oracle => s.k_oracle.is_some_and(|ko| k >= ko),
        };
        if switch_now && !switched {
            switched = true;
            out.switch_step = Some(k);
        }
        // 5. Control (§5): the TDC, the torque accumulators, the measured-error window.
        let gain = if switched { s.k2 } else { s.k1 };
        let tau: [f64; 3] = std::array::from_fn(|j| {
            let ed = row.qd[j] - qdm[j];
            let sv = ed + s.kd[j] * e[j];
            let sig = if s.sat {
                (sv / s.phi).clamp(-1.0, 1.0)
            } else if sv >= 0.0 {
                1.0
            } else {
                -1.0
            };
            let u = row.qdd[j] + s.kd[j] * ed + gain[j] * sig;
            let base = if k < 2 {
                s.g_nominal[j]
            } else {
                tau_prev[j] - s.mbar[j] * ((qm[j] - 2.0 * qm1[j] + qm2[j]) / (ts * ts))
            };
            (base + s.mbar[j] * u).clamp(-s.limit[j], s.limit[j])
        });
        for j in 0..3 {
            tau_sq[j] += tau[j] * tau[j];
            tau_peak[j] = tau_peak[j].max(tau[j].abs());
            if k >= 1 {
                tau_tv[j] += (tau[j] - tau_prev[j]).abs();
            }
        }
        if k >= s.k_f {
            meas_post.add(&arm.errors(row, &qm));
        }
        // 6. Predict (§6.1, §6.2): series-parallel, ξ_k = m_k.
        let x = [m[0], m[1], m[2], m[3], m[4], m[5], tau[0], tau[1], tau[2]];
        let y = forward(s.net, &x);
        p_prev = std::array::from_fn(|c| if s.increment { m[c] + y[c] } else { y[c] });
        // 7. Integrate (§4 loss of effectiveness, §1.3), then the history shift.
        let tau_a: [f64; 3] = std::array::from_fn(|j| {
            if active && s.kind == FaultKind::LossOfEffectiveness && s.faulty[j] {
                (1.0 - s.magnitude) * tau[j]
            } else {
                tau[j]
            }
        });
        arm.integrate(t, ts, substeps, &mut q, &mut qd, &tau_a);
        qm2 = qm1;
        qm1 = qm;
        tau_prev = tau;
    }
    // §10: the columns.
    let diverged = out.diverged_step.is_some();
    out.alarm_step = alarm.map(|a| a.0);
    out.isolated_joint = alarm.map(|a| a.1);
    out.false_alarm = alarm.is_some_and(|a| !faulty_kind || a.0 < s.k_f);
    out.detected = faulty_kind && alarm.is_some_and(|a| a.0 >= s.k_f);
    if out.detected {
        let (ka, joint) = alarm.unwrap();
        out.detection_delay = Some(ka as f64 * ts - s.onset);
        out.isolation_correct = Some(s.faulty[joint as usize - 1]);
    }
    let pre_kept = !diverged || out.diverged_step.is_some_and(|kd| kd >= s.k_f);
    out.rms_err_pre = if pre_kept { pre.rms() } else { [None; 4] };
    if !diverged {
        out.rms_err_post = post.rms();
        out.max_err_post = post.peak();
        out.rms_meas_err_post = meas_post.rms();
        out.tau_rms = std::array::from_fn(|j| Some((tau_sq[j] / steps as f64).sqrt()));
        out.tau_peak = tau_peak.map(Some);
        out.tau_tv = tau_tv.map(Some);
    }
    out.fault_free_exposure = exposure as f64 * ts;
    out.z_steps = zn;
    let n = zn as f64;
    out.z_rms = std::array::from_fn(|c| (zn >= 1).then(|| (zsq[c] / n).sqrt()));
    out.z_lag1 = std::array::from_fn(|c| {
        (zn >= 2).then(|| {
            let mean = zsum[c] / n;
            (zlag[c] / (n - 1.0) - mean * mean) / (zsq[c] / n - mean * mean)
        })
    });
    out
}

// ---------------------------------------------------------------- comparison

/// |a − b| / max(|a|, |b|, 1e-300); null against null is 0, null against a
/// number is infinite (§13).
const GROUPS: [&str; 11] = [
    "rms_err_pre",
    "rms_err_post",
    "max_err_post",
    "rms_meas_err_post",
    "tau_rms",
    "tau_peak",
    "tau_tv",
    "detection_delay",
    "fault_free_exposure",
    "z_rms",
    "z_lag1",
];

/// The worst relative difference per column group of [`GROUPS`].
fn group_differences(a: &Columns, b: &Outcome) -> [f64; 11] {
    let worst =
        |xs: &[Option<f64>], ys: &[Option<f64>]| xs.iter().zip(ys).map(|(x, y)| rel(*x, *y)).fold(0.0, f64::max);
    [
        worst(&a.rms_err_pre, &b.rms_err_pre),
        worst(&a.rms_err_post, &b.rms_err_post),
        worst(&a.max_err_post, &b.max_err_post),
        worst(&a.rms_meas_err_post, &b.rms_meas_err_post),
        worst(&a.tau_rms, &b.tau_rms),
        worst(&a.tau_peak, &b.tau_peak),
        worst(&a.tau_tv, &b.tau_tv),
        rel(a.detection_delay, b.detection_delay),
        rel(Some(a.fault_free_exposure), Some(b.fault_free_exposure)),
        worst(&a.z_rms, &b.z_rms),
        worst(&a.z_lag1, &b.z_lag1),
    ]
}

/// The worst over the 16 error and 9 torque columns (§13).
fn error_torque_difference(a: &Columns, b: &Outcome) -> f64 {
    group_differences(a, b)[..7].iter().copied().fold(0.0, f64::max)
}

/// The 16 error and 9 torque columns of a run of this implementation and
/// of an engine's outcome, in one order.
fn error_torque_columns(a: &Columns, b: &Outcome) -> Vec<(Option<f64>, Option<f64>)> {
    let mut v = Vec::new();
    for (x, y) in [
        (&a.rms_err_pre, &b.rms_err_pre),
        (&a.rms_err_post, &b.rms_err_post),
        (&a.max_err_post, &b.max_err_post),
        (&a.rms_meas_err_post, &b.rms_meas_err_post),
    ] {
        v.extend(x.iter().copied().zip(y.iter().copied()));
    }
    for (x, y) in [(&a.tau_rms, &b.tau_rms), (&a.tau_peak, &b.tau_peak), (&a.tau_tv, &b.tau_tv)] {
        v.extend(x.iter().copied().zip(y.iter().copied()));
    }
    v
}

/// §13's rule behind an encoder: per column, whether the 99.9 % paired t
/// interval of the mean per-instance difference holds 0 (pairs where both
/// have the column); returns (columns that hold, columns tested).
fn paired_t_holds(pairs: &[(&Columns, &Outcome)]) -> (usize, usize) {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    let (mut holds, mut tested) = (0, 0);
    for col in 0..25 {
        let d: Vec<f64> = pairs
            .iter()
            .filter_map(|(a, b)| match error_torque_columns(a, b)[col] {
                (Some(x), Some(y)) => Some(x - y),
                _ => None,
            })
            .collect();
        if d.len() < 2 {
            continue;
        }
        tested += 1;
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let t = StudentsT::new(0.0, 1.0, n - 1.0).unwrap().inverse_cdf(0.9995);
        if mean.abs() <= t * sd / n.sqrt() {
            holds += 1;
        }
    }
    (holds, tested)
}

/// Whether the discrete columns agree: alarm step and joint, switch step,
/// divergence, and the alarm's meaning (§10.3).
fn discrete_same(a: &Columns, b: &Outcome) -> bool {
    a.alarm_step == b.alarm_step
        && a.isolated_joint == b.isolated_joint
        && a.switch_step == b.switch_step
        && a.diverged_step == b.diverged_step
        && b.diverged == b.diverged_step.is_some()
        && a.false_alarm == b.false_alarm
        && a.detected == b.detected
        && a.isolation_correct == b.isolation_correct
        && a.z_steps == b.z_steps
}

#[test]
fn philox_and_draws_match_the_check_values() {
    // §9.1 and §9.2's check values.
    assert_eq!(philox([0; 4], [0, 0]), [0x6627_E8D5, 0xE169_C58D, 0xBC57_AC4C, 0x9B00_DBD8]);
    assert_eq!(normal(7, 3, 10, 0), -0.34600081766733043);
    // §9.4's: replicate 6 of h_tradeoff (seed 20261214, common random numbers),
    // onset uniform [3, 7], payload uniform [0, 0.01], joint one_of [1, 2, 3],
    // bias magnitude log-uniform [1e-5, 1e-2].
    let (seed, key) = (20261214, 6);
    let onset = Draw::Uniform(3.0, 7.0).value(uniform(seed, key, SETUP, 1));
    assert_eq!(onset, 6.409787881653756);
    assert_eq!(step_at(onset, 0.01), 641);
    assert_eq!(Draw::Uniform(0.0, 0.01).value(uniform(seed, key, SETUP, 3)), 0.007609027418075129);
    assert_eq!(one_of(&JOINTS, uniform(seed, key, SETUP, 2)), 2);
    let magnitude = Draw::LogUniform(1e-5, 1e-2).value(uniform(seed, key, SETUP, 0));
    assert_eq!(magnitude, 0.008698962070369404);
    // §4's examples of k(t).
    assert_eq!((step_at(0.5, 0.01), step_at(5.0, 0.01), step_at(2.345, 0.01)), (50, 500, 235));
}

#[test]
fn independent_f64_agrees_with_the_engines() {
    let study = Study::from_text(STUDY, "independent.toml", &repo().join("studies"), "independent").unwrap();
    let ctx = &study.context;
    assert_eq!((ctx.ts, ctx.steps, ctx.substeps), (0.005, 600, 10));
    let n = study.instance_count();
    let instances: Vec<Instance> = (0..n as u32).map(|i| study.instance(i)).collect();
    // The reference rows' xyz is FK(q_ref) on the nominal arm (§3.3, §3.6).
    let mut fk_gap: f64 = 0.0;
    for reference in &ctx.references {
        for row in &reference.rows {
            let (a1, a2, q) = (reference.a1, reference.a2, row.q);
            let p = Vector3::new(
                a1 * q[0].cos() + a2 * (q[0] + q[1]).cos(),
                a1 * q[0].sin() + a2 * (q[0] + q[1]).sin(),
                q[2],
            );
            fk_gap = fk_gap.max((p - row.xyz).amax());
        }
    }
    eprintln!("{} references: largest |FK(q_ref) - xyz_ref| = {fk_gap:.3e} m", ctx.references.len());
    assert!(fk_gap < 1e-12);

    let mine: Vec<Columns> = instances
        .iter()
        .map(|inst| simulate(&setup(&study, inst), ctx.seed, ctx.ts, ctx.steps, ctx.substeps))
        .collect();
    let f64_out = Engine::CpuF64.run(&instances, ctx, &|_| {});
    let f32_out = Engine::CpuF32.run(&instances, ctx, &|_| {});

    // f64 against f64: every column within 1e-6, every discrete column identical.
    let mut worst = [0.0f64; 11];
    let mut discrete = 0;
    for (i, (a, b)) in mine.iter().zip(&f64_out).enumerate() {
        assert_eq!(b.index, i as u32);
        let d = group_differences(a, b);
        for g in 0..GROUPS.len() {
            worst[g] = worst[g].max(d[g]);
        }
        if discrete_same(a, b) {
            discrete += 1;
        } else {
            eprintln!("instance {i} ({}): mine {a:?}\nengine {b:?}", study.cell_label(b.cell as usize));
        }
        if d.iter().any(|&x| !(x <= 1e-6)) {
            eprintln!("instance {i} ({}): group differences {d:?}", study.cell_label(b.cell as usize));
        }
    }
    eprintln!("independent f64 vs cpu-f64 on {n} instances, worst relative difference per column group:");
    for g in 0..GROUPS.len() {
        eprintln!("  {:<20} {:.3e}", GROUPS[g], worst[g]);
    }
    let alarms = mine.iter().filter(|a| a.alarm_step.is_some()).count();
    let switches = mine.iter().filter(|a| a.switch_step.is_some()).count();
    let detected = mine.iter().filter(|a| a.detected).count();
    let diverged = mine.iter().filter(|a| a.diverged_step.is_some()).count();
    eprintln!(
        "  alarm, switch, divergence and alarm meaning identical for {discrete} of {n} \
         ({alarms} with an alarm, {detected} detected, {switches} switched, {diverged} diverged)"
    );
    for cell in 0..study.cells.len() {
        let runs: Vec<&Columns> =
            mine[cell * study.replicates as usize..][..study.replicates as usize].iter().collect();
        let count = |f: &dyn Fn(&Columns) -> bool| runs.iter().filter(|a| f(a)).count();
        eprintln!(
            "  cell {cell:>2} {:<34} alarms {} (false {}, detected {}), switched {}, diverged {}",
            study.cell_label(cell),
            count(&|a| a.alarm_step.is_some()),
            count(&|a| a.false_alarm),
            count(&|a| a.detected),
            count(&|a| a.switch_step.is_some()),
            count(&|a| a.diverged_step.is_some()),
        );
    }
    assert_eq!(discrete, n);
    assert!(worst.iter().all(|&w| w <= 1e-6), "{worst:?}");

    // f32 against (independent) f64: §13's looser rule (95 % at t_s < 10 ms);
    // behind an encoder §13 states agreement statistically only, so those
    // instances are counted apart.
    let encoder = |i: usize| instances[i].resolution.iter().any(|&r| r > 0.0);
    let (mut n_plain, mut within, mut alarm_same, mut sign_misses) = (0, 0, 0, 0);
    let (mut n_enc, mut enc_within, mut enc_alarm_same) = (0, 0, 0);
    let mut enc_pairs = Vec::new();
    for (i, (a, b)) in mine.iter().zip(&f32_out).enumerate() {
        let close = error_torque_difference(a, b) <= 1e-2;
        let same = a.alarm_step == b.alarm_step && a.isolated_joint == b.isolated_joint;
        if encoder(i) {
            n_enc += 1;
            enc_within += close as usize;
            enc_alarm_same += same as usize;
            enc_pairs.push((a, b));
            continue;
        }
        n_plain += 1;
        within += close as usize;
        alarm_same += same as usize;
        if !close && instances[i].gains.law == Law::Sign {
            sign_misses += 1;
        }
    }
    let (enc_holds, enc_tested) = paired_t_holds(&enc_pairs);
    eprintln!(
        "cpu-f32 vs independent f64 on {n_plain} instances without an encoder: every error and torque column \
         within 1 % for {within} ({sign_misses} of the rest under the sign law), alarm step and joint identical \
         for {alarm_same}; on {n_enc} behind an encoder: {enc_within} and {enc_alarm_same}, \
         the 99.9 % paired t interval holds 0 for {enc_holds} of {enc_tested} columns"
    );
    assert_eq!(enc_holds, enc_tested, "§13's paired rule behind an encoder");
    assert!(within as f64 >= 0.95 * n_plain as f64);
    assert!(alarm_same as f64 >= 0.99 * n_plain as f64);
    // The study-level mean post-fault task-space error inside the other's 95 % interval.
    let post = |v: Vec<Option<f64>>| -> (f64, f64) {
        let xs: Vec<f64> = v.into_iter().flatten().collect();
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (xs.len() as f64 - 1.0)).sqrt();
        (m, 1.96 * sd / (xs.len() as f64).sqrt())
    };
    let (m64, ci64) = post(mine.iter().map(|a| a.rms_err_post[3]).collect());
    let (m32, ci32) = post(f32_out.iter().map(|b| b.rms_err_post[3]).collect());
    eprintln!("mean rms_err_post_xyz: independent f64 {m64:.6e} ± {ci64:.2e}, cpu-f32 {m32:.6e} ± {ci32:.2e}");
    assert!((m64 - m32).abs() <= ci64.min(ci32));
}
