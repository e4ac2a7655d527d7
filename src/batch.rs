//! The f32 engine: the step of [`crate::sim`] for [`LANES`] instances at a
//! time, structure-of-arrays, in single precision. It is the CPU mirror of
//! the GPU shader (same operations in the same order) and the fast CPU path;
//! the f64 [`crate::sim`] stays the accuracy reference. Parity between the
//! two is held by tests to MODEL.md §9.
//!
//! Lanes of one block share the predictor and classifier (instances are
//! grouped by them); everything else is per lane. Per-lane choices (fault
//! kind, control law, rule, switching) are computed for all lanes and
//! selected, so the code has no per-lane branches.

use crate::Real;
use crate::controller::SwitchRule;
use crate::detector::{Alarm, Rule, channel_joint};
use crate::faults::FaultKind;
use crate::layout::Params32;
use crate::mlp::{ClassifierWeights, Mlp, PredictorWeights, Target};
use crate::rng;
use crate::sim::{Accumulated, Context, DIVERGENCE_LIMIT, Instance, NO_CLASSIFIER, Outcome, Window, finish};
use crate::simd::{LANES, M, V, normal_lanes, sin_cos, tanh};

const NONE: u32 = crate::layout::NO_STEP;

/// An MLP in f32 with precomputed reciprocal spreads.
#[derive(Clone, Debug)]
pub struct Mlp32 {
    pub inputs: usize,
    pub hidden: usize,
    pub outputs: usize,
    pub w1: Vec<f32>,
    pub b1: Vec<f32>,
    pub w2: Vec<f32>,
    pub b2: Vec<f32>,
    pub in_mean: Vec<f32>,
    pub in_inv_std: Vec<f32>,
    pub out_mean: Vec<f32>,
    pub out_std: Vec<f32>,
}

impl Mlp32 {
    pub fn from_f64(m: &Mlp) -> Mlp32 {
        let f = |v: &Vec<Real>| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        Mlp32 {
            inputs: m.inputs,
            hidden: m.hidden,
            outputs: m.outputs,
            w1: f(&m.w1),
            b1: f(&m.b1),
            w2: f(&m.w2),
            b2: f(&m.b2),
            in_mean: f(&m.in_mean),
            in_inv_std: m.in_std.iter().map(|&s| (1.0 / s) as f32).collect(),
            out_mean: f(&m.out_mean),
            out_std: f(&m.out_std),
        }
    }

    /// Lane-wise forward pass: `x` raw inputs, `out` de-normalised outputs.
    #[inline(always)]
    fn forward(&self, x: &[V], out: &mut [V]) {
        let mut xn = [V::zero(); 16];
        for i in 0..self.inputs {
            xn[i] = (x[i] - self.in_mean[i]) * self.in_inv_std[i];
        }
        let mut h = [V::zero(); crate::mlp::MAX_HIDDEN];
        for j in 0..self.hidden {
            let row = &self.w1[j * self.inputs..(j + 1) * self.inputs];
            let mut acc = V::splat(self.b1[j]);
            for i in 0..self.inputs {
                acc += xn[i] * row[i];
            }
            h[j] = tanh(acc);
        }
        for o in 0..self.outputs {
            let row = &self.w2[o * self.hidden..(o + 1) * self.hidden];
            let mut acc = V::splat(self.b2[o]);
            for j in 0..self.hidden {
                acc += h[j] * row[j];
            }
            out[o] = acc * self.out_std[o] + self.out_mean[o];
        }
    }
}

/// One path in f32, in the form the deviation-state engine needs. Every
/// difference of reference values is taken in f64 here, once, so the engine
/// never subtracts two large f32 numbers.
#[derive(Clone, Debug, Default)]
pub struct Track32 {
    /// q_ref,k split as hi + lo (both f32), so differences stay exact.
    pub q_hi: Vec<[f32; 3]>,
    pub q_lo: Vec<[f32; 3]>,
    pub qd: Vec<[f32; 3]>,
    pub qdd: Vec<[f32; 3]>,
    /// q̇_ref,k − (q_ref,k − q_ref,k−1) / t_s (0 at k = 0).
    pub vel_corr: Vec<[f32; 3]>,
    /// (q_ref,k − 2 q_ref,k−1 + q_ref,k−2) / t_s² (0 for k < 2).
    pub acc_corr: Vec<[f32; 3]>,
    /// (q, q̇)_ref,k+1 − (q, q̇)_ref,k (0 at the last step).
    pub inc: Vec<[f32; 6]>,
    /// (q, q̇, q̈)_ref at every RK4 stage time t_k + i h/2, i = 0 … 2S−1,
    /// row k·2S + i, and one final row at K t_s.
    pub fine: Vec<[f32; 9]>,
}

impl Track32 {
    pub(crate) fn new(r: &crate::trajectory::Reference, substeps: u32) -> Track32 {
        let n = r.rows.len();
        let ts = r.ts;
        let f3 = |v: crate::model::Vec3| [v.x as f32, v.y as f32, v.z as f32];
        let q = |k: usize| r.rows[k].q;
        let mut t = Track32::default();
        for k in 0..n {
            let hi = f3(q(k));
            t.q_hi.push(hi);
            t.q_lo.push(std::array::from_fn(|j| (q(k)[j] - hi[j] as f64) as f32));
            t.qd.push(f3(r.rows[k].qd));
            t.qdd.push(f3(r.rows[k].qdd));
            t.vel_corr.push(if k >= 1 { f3(r.rows[k].qd - (q(k) - q(k - 1)) / ts) } else { [0.0; 3] });
            t.acc_corr.push(if k >= 2 { f3((q(k) - q(k - 1) * 2.0 + q(k - 2)) / (ts * ts)) } else { [0.0; 3] });
            t.inc.push(if k + 1 < n {
                let (a, b) = (&r.rows[k], &r.rows[k + 1]);
                let dq = b.q - a.q;
                let dqd = b.qd - a.qd;
                [dq.x, dq.y, dq.z, dqd.x, dqd.y, dqd.z].map(|x| x as f32)
            } else {
                [0.0; 6]
            });
        }
        let per_step = 2 * substeps as usize;
        let h = ts / substeps as f64;
        for i in 0..=n * per_step {
            let time = i as f64 * 0.5 * h;
            let j = r.at(time);
            let row = [j.q.x, j.q.y, j.q.z, j.qd.x, j.qd.y, j.qd.z, j.qdd.x, j.qdd.y, j.qdd.z];
            t.fine.push(row.map(|x| x as f32));
        }
        t
    }
}

/// The study context converted once to f32.
pub struct Context32 {
    pub seed: u64,
    pub ts: f32,
    pub steps: u32,
    pub substeps: u32,
    pub tracks: Vec<Track32>,
    pub predictors: Vec<(Mlp32, bool)>,
    pub classifiers: Vec<Mlp32>,
}

impl Context32 {
    pub fn new(ctx: &Context) -> Context32 {
        Context32 {
            seed: ctx.seed,
            ts: ctx.ts as f32,
            steps: ctx.steps,
            substeps: ctx.substeps,
            tracks: ctx.references.iter().map(|r| Track32::new(r, ctx.substeps)).collect(),
            predictors: ctx
                .predictors
                .iter()
                .map(|p: &PredictorWeights| (Mlp32::from_f64(&p.net), p.target == Target::Increment))
                .collect(),
            classifiers: ctx.classifiers.iter().map(|c: &ClassifierWeights| Mlp32::from_f64(&c.net)).collect(),
        }
    }
}

/// Per-lane parameters of one block, in f32.
struct Lanes {
    a1: V,
    a2: V,
    /// M11 = m_a + 2β c2, M12 = m_c + β c2, M22 = m_c, M33 = m3 + payload.
    m_a: V,
    m_c: V,
    beta: V,
    m33: V,
    gravity3: V,
    friction: [V; 3],
    dist_offset: [V; 3],
    dist_amplitude: [V; 3],
    dist_omega: [V; 3],
    mbar: [V; 3],
    kd: [V; 3],
    k1: [V; 3],
    k2: [V; 3],
    torque_limit: [V; 3],
    alpha: V,
    inv_phi: V,
    sat: M,
    gravity_nominal: V,
    switching: [u32; LANES],
    kind: [u32; LANES],
    joint_mask: [u32; LANES],
    onset_step: [u32; LANES],
    magnitude: V,
    onset: V,
    rule: [u32; LANES],
    h: V,
    arm_step: [u32; LANES],
    lambda: V,
    cusum_drift: V,
    cusum_threshold: V,
    inv_sigma: [V; 6],
    noise_sigma: [V; 3],
    index: [u32; LANES],
    trajectory: [u32; LANES],
    parallel: M,
    window: [u32; LANES],
    start_at_rest: M,
    /// Some lane has a nonzero disturbance.
    disturbed: bool,
}

/// Gathers the lanes of a block from the f32 constants both backends share.
fn lanes_of(block: &[Instance; LANES]) -> Lanes {
    let ps: [Params32; LANES] = std::array::from_fn(|l| Params32::from_instance(&block[l]));
    let v = |f: &dyn Fn(&Params32) -> f32| V::from_fn(|l| f(&ps[l]));
    let v3 = |f: &dyn Fn(&Params32) -> [f32; 3]| [0, 1, 2].map(|j| V::from_fn(|l| f(&ps[l])[j]));
    let u = |f: &dyn Fn(&Params32) -> u32| std::array::from_fn(|l| f(&ps[l]));
    let m = |f: &dyn Fn(&Params32) -> bool| M(std::array::from_fn(|l| f(&ps[l])));
    Lanes {
        a1: v(&|p| p.a1),
        a2: v(&|p| p.a2),
        m_a: v(&|p| p.m_a),
        m_c: v(&|p| p.m_c),
        beta: v(&|p| p.beta),
        m33: v(&|p| p.m33),
        gravity3: v(&|p| p.gravity3),
        friction: v3(&|p| p.friction),
        dist_offset: v3(&|p| p.dist_offset),
        dist_amplitude: v3(&|p| p.dist_amplitude),
        dist_omega: v3(&|p| p.dist_omega),
        mbar: v3(&|p| p.mbar),
        kd: v3(&|p| p.kd),
        k1: v3(&|p| p.k1),
        k2: v3(&|p| p.k2),
        torque_limit: v3(&|p| p.torque_limit),
        alpha: v(&|p| p.alpha),
        inv_phi: v(&|p| p.inv_phi),
        sat: m(&|p| p.sat != 0),
        gravity_nominal: v(&|p| p.gravity_nominal),
        switching: u(&|p| p.switching),
        kind: u(&|p| p.kind),
        joint_mask: u(&|p| p.joint_mask),
        onset_step: u(&|p| p.onset_step),
        magnitude: v(&|p| p.magnitude),
        onset: v(&|p| p.onset),
        rule: u(&|p| p.rule),
        h: v(&|p| p.h),
        arm_step: u(&|p| p.arm_step),
        lambda: v(&|p| p.lambda),
        cusum_drift: v(&|p| p.cusum_drift),
        cusum_threshold: v(&|p| p.cusum_threshold),
        inv_sigma: [0, 1, 2, 3, 4, 5].map(|c| V::from_fn(|l| ps[l].inv_sigma[c])),
        noise_sigma: v3(&|p| p.noise_sigma),
        index: u(&|p| p.index),
        trajectory: u(&|p| p.trajectory),
        parallel: m(&|p| p.parallel != 0),
        window: u(&|p| p.window),
        start_at_rest: m(&|p| p.start_at_rest != 0),
        disturbed: ps.iter().any(Params32::disturbed),
    }
}

#[inline(always)]
fn lane_mask(f: impl Fn(usize) -> bool) -> M {
    M(std::array::from_fn(f))
}

/// |q_ref − q| per joint and |FK(q_ref) − FK(q)| for q = q_ref + d, with the
/// task-space difference from cos(a + d) − cos a = −2 sin(a + d/2) sin(d/2)
/// (and its sine twin), so a small d is not lost against a large a.
#[inline(always)]
fn errors(p: &Lanes, q_ref: &[V; 3], d: &[V; 3]) -> [V; 4] {
    let d12 = d[0] + d[1];
    let (s1m, c1m) = sin_cos(q_ref[0] + d[0] * 0.5);
    let (s12m, c12m) = sin_cos(q_ref[0] + q_ref[1] + d12 * 0.5);
    let (sh1, _) = sin_cos(d[0] * 0.5);
    let (sh12, _) = sin_cos(d12 * 0.5);
    let dx = (p.a1 * s1m * sh1 + p.a2 * s12m * sh12) * -2.0;
    let dy = (p.a1 * c1m * sh1 + p.a2 * c12m * sh12) * 2.0;
    let dz = d[2];
    [d[0].abs(), d[1].abs(), d[2].abs(), (dx * dx + dy * dy + dz * dz).sqrt()]
}

/// q̈ from the equation of motion, lane-wise, in the order of the f64 path.
#[inline(always)]
fn accel(p: &Lanes, q: &[V; 3], qd: &[V; 3], tau: &[V; 3], t: f32, disturbed: bool) -> [V; 3] {
    let (s2, c2) = sin_cos(q[1]);
    let m11 = p.m_a + p.beta * c2 * 2.0;
    let m12 = p.m_c + p.beta * c2;
    let m22 = p.m_c;
    let bs2 = p.beta * s2;
    let cor = [-bs2 * (qd[0] * qd[1] * 2.0 + qd[1] * qd[1]), bs2 * qd[0] * qd[0], V::zero()];
    let grav = [V::zero(), V::zero(), p.gravity3];
    let mut r = [V::zero(); 3];
    for j in 0..3 {
        let mut bias = cor[j] + grav[j] + p.friction[j] * qd[j];
        if disturbed {
            let (s, _) = sin_cos(p.dist_omega[j] * t);
            bias += p.dist_offset[j] + p.dist_amplitude[j] * s;
        }
        r[j] = tau[j] - bias;
    }
    let det = m11 * m22 - m12 * m12;
    [(m22 * r[0] - m12 * r[1]) / det, (m11 * r[1] - m12 * r[0]) / det, r[2] / p.m33]
}

/// δq̈ = q̈(q_ref + δq, q̇_ref + δq̇, τ) − q̈_ref for one RK4 stage, with
/// `r` the reference (q, q̇, q̈) at the stage time.
#[inline(always)]
fn deviation_accel(
    p: &Lanes,
    r: &[V; 9],
    dq: &[V; 3],
    dqd: &[V; 3],
    tau: &[V; 3],
    time: f32,
    disturbed: bool,
) -> [V; 3] {
    let q = [r[0] + dq[0], r[1] + dq[1], r[2] + dq[2]];
    let qd = [r[3] + dqd[0], r[4] + dqd[1], r[5] + dqd[2]];
    let a = accel(p, &q, &qd, tau, time, disturbed);
    [a[0] - r[6], a[1] - r[7], a[2] - r[8]]
}

/// Records `joint` as the alarm of each lane where `when` holds and no
/// lower channel fired at this step.
#[inline(always)]
fn first_fire(fired: &mut [u32; LANES], when: M, joint: u32) {
    for l in 0..LANES {
        if when.0[l] && fired[l] == 0 {
            fired[l] = joint;
        }
    }
}

#[inline(always)]
fn add3(a: &[V; 3], b: &[V; 3], c: f32) -> [V; 3] {
    [a[0] + b[0] * c, a[1] + b[1] * c, a[2] + b[2] * c]
}

/// Per-block mutable state. Positions and velocities are deviations from
/// the reference at the current time (δq = q − q_ref): small numbers, so
/// f32 keeps their digits where the absolute values would lose them.
struct State {
    dq: [V; 3],
    dqd: [V; 3],
    tau_prev: [V; 3],
    /// δq_m at k − 1 and k − 2 (each relative to its own step's reference).
    dqm_prev: [V; 3],
    dqm_prev2: [V; 3],
    /// Prediction for this step, relative to this step's reference.
    dpred: [V; 6],
    /// A stuck sensor's frozen δq_m and the step it belongs to.
    frozen: [V; 3],
    frozen_step: [u32; LANES],
    switched: M,
    counts: [V; 6],
    cusum: [V; 6],
    alarm_step: [u32; LANES],
    alarm_joint: [u32; LANES],
    switch_step: [u32; LANES],
    diverged_step: [u32; LANES],
    alive: M,
    // Accumulators.
    pre_n: V,
    pre_sq: [V; 4],
    post_n: V,
    post_sq: [V; 4],
    post_max: [V; 4],
    meas_sq: [V; 4],
    tau_sq: [V; 3],
    tau_peak: [V; 3],
    tau_tv: [V; 3],
    exposure: V,
}

/// Simulates one block of LANES instances (all with the same predictor and
/// classifier) and returns their outcomes in lane order. Inlined into each
/// target-feature wrapper so every one gets its own vector code.
#[inline(always)]
fn simulate_block(block: &[Instance; LANES], ctx: &Context32) -> Vec<Outcome> {
    let p = lanes_of(block);
    let (net, increment) = &ctx.predictors[block[0].predictor as usize];
    let classifier = (block[0].classifier != NO_CLASSIFIER).then(|| &ctx.classifiers[block[0].classifier as usize]);
    let ts = ctx.ts;
    let seed = ctx.seed;
    let tracks: [&Track32; LANES] = std::array::from_fn(|l| &ctx.tracks[p.trajectory[l] as usize]);
    let one_track = p.trajectory.iter().all(|&t| t == p.trajectory[0]);
    // Lane-wise reference values; a broadcast when the block shares one path.
    let gather3 = |f: &dyn Fn(&Track32) -> [f32; 3]| -> [V; 3] {
        if one_track {
            f(tracks[0]).map(V::splat)
        } else {
            let rows: [[f32; 3]; LANES] = std::array::from_fn(|l| f(tracks[l]));
            [0, 1, 2].map(|j| V::from_fn(|l| rows[l][j]))
        }
    };
    let fine = |i: usize| -> [V; 9] {
        if one_track {
            tracks[0].fine[i].map(V::splat)
        } else {
            std::array::from_fn(|c| V::from_fn(|l| tracks[l].fine[i][c]))
        }
    };
    let any_noise = p.noise_sigma.iter().any(|s| s.0.iter().any(|&x| x > 0.0));
    let any_fault_noise = p.kind.iter().any(|&k| k == FaultKind::Noise as u32);
    let disturbed = p.disturbed;
    let any_cusum = p.rule.iter().any(|&r| r == Rule::Cusum as u32);
    let any_parallel = p.parallel.any();
    let g_nom = [V::zero(), V::zero(), p.gravity_nominal];
    let qd0 = gather3(&|t| t.qd[0]);

    let mut s = State {
        dq: [V::zero(); 3],
        dqd: [0, 1, 2].map(|j| p.start_at_rest.select(-qd0[j], V::zero())),
        tau_prev: [V::zero(); 3],
        dqm_prev: [V::zero(); 3],
        dqm_prev2: [V::zero(); 3],
        dpred: [V::zero(); 6],
        frozen: [V::zero(); 3],
        frozen_step: [NONE; LANES],
        switched: M::splat(false),
        counts: [V::zero(); 6],
        cusum: [V::zero(); 6],
        alarm_step: [NONE; LANES],
        alarm_joint: [0; LANES],
        switch_step: [NONE; LANES],
        diverged_step: [NONE; LANES],
        alive: M::splat(true),
        pre_n: V::zero(),
        pre_sq: [V::zero(); 4],
        post_n: V::zero(),
        post_sq: [V::zero(); 4],
        post_max: [V::zero(); 4],
        meas_sq: [V::zero(); 4],
        tau_sq: [V::zero(); 3],
        tau_peak: [V::zero(); 3],
        tau_tv: [V::zero(); 3],
        exposure: V::zero(),
    };
    let one = V::splat(1.0);
    let per_step = 2 * ctx.substeps as usize;

    for k in 0..ctx.steps {
        let ku = k as usize;
        let t = k as f32 * ts;
        let rq = gather3(&|t| t.q_hi[ku]);
        let rqd = gather3(&|t| t.qd[ku]);
        let rqdd = gather3(&|t| t.qdd[ku]);

        // 1. Divergence, then the true-error windows.
        let err = errors(&p, &rq, &s.dq);
        let bad = lane_mask(|l| {
            let finite = s.dq.iter().chain(s.dqd.iter()).all(|v| v.0[l].is_finite());
            !finite || (0..3).any(|j| !(err[j].0[l] <= DIVERGENCE_LIMIT[j] as f32))
        });
        for l in 0..LANES {
            if s.alive.0[l] && bad.0[l] {
                s.diverged_step[l] = k;
            }
        }
        s.alive = s.alive.and(bad.not());
        if !s.alive.any() {
            break;
        }
        let in_pre = lane_mask(|l| s.alive.0[l] && k >= p.arm_step[l] && k < p.onset_step[l]);
        let in_post = lane_mask(|l| s.alive.0[l] && k >= p.onset_step[l]);
        s.pre_n += in_pre.select(one, V::zero());
        s.post_n += in_post.select(one, V::zero());
        for i in 0..4 {
            let sq = err[i] * err[i];
            s.pre_sq[i] += in_pre.select(sq, V::zero());
            s.post_sq[i] += in_post.select(sq, V::zero());
            s.post_max[i] = in_post.select(s.post_max[i].max(err[i]), s.post_max[i]);
        }

        // 2. Measurement (as δq_m = q_m − q_ref,k): noise, sensor fault,
        //    backward-difference velocity.
        let active = lane_mask(|l| p.kind[l] != FaultKind::None as u32 && k >= p.onset_step[l]);
        let mut dqm = s.dq;
        for j in 0..3 {
            if any_noise {
                let n = normal_lanes(seed, &p.index, k, rng::MEAS_NOISE + j as u32);
                dqm[j] = dqm[j] + p.noise_sigma[j] * n;
            }
            let hit = lane_mask(|l| active.0[l] && p.joint_mask[l] & (1 << j) != 0);
            let is = |kind: FaultKind| lane_mask(|l| hit.0[l] && p.kind[l] == kind as u32);
            dqm[j] = is(FaultKind::Bias).select(dqm[j] + p.magnitude, dqm[j]);
            dqm[j] = is(FaultKind::Drift).select(dqm[j] + p.magnitude * (V::splat(t) - p.onset), dqm[j]);
            if any_fault_noise {
                let n = normal_lanes(seed, &p.index, k, rng::FAULT_NOISE + j as u32);
                dqm[j] = is(FaultKind::Noise).select(dqm[j] + p.magnitude * n, dqm[j]);
            }
        }
        let stuck = lane_mask(|l| active.0[l] && p.kind[l] == FaultKind::Stuck as u32);
        if stuck.any() {
            for l in 0..LANES {
                if !stuck.0[l] {
                    continue;
                }
                if s.frozen_step[l] == NONE {
                    // Frozen at q_m,k_f−1; with k_f = 0 at the fault-free q_m,0.
                    let (src, step) = if k == 0 { (dqm, 0) } else { (s.dqm_prev, k - 1) };
                    for j in 0..3 {
                        s.frozen[j].0[l] = src[j].0[l];
                    }
                    s.frozen_step[l] = step;
                }
                let (f, tr) = (s.frozen_step[l] as usize, tracks[l]);
                for j in (0..3).filter(|&j| p.joint_mask[l] & (1 << j) != 0) {
                    // q_m = q_m,frozen: relative to this step's reference.
                    let shift = (tr.q_hi[f][j] - tr.q_hi[ku][j]) + (tr.q_lo[f][j] - tr.q_lo[ku][j]);
                    dqm[j].0[l] = s.frozen[j].0[l] + shift;
                }
            }
        }
        let vel_corr = gather3(&|t| t.vel_corr[ku]);
        let dqdm: [V; 3] = if k == 0 { s.dqd } else { [0, 1, 2].map(|j| (dqm[j] - s.dqm_prev[j]) / ts - vel_corr[j]) };
        let dmeasured = [dqm[0], dqm[1], dqm[2], dqdm[0], dqdm[1], dqdm[2]];

        // 3–4. Residual and decision rule.
        let watching = lane_mask(|l| s.alive.0[l] && k >= 1 && k >= p.arm_step[l] && s.alarm_step[l] == NONE);
        let mut fired = [0u32; LANES];
        if k >= 1 && watching.any() {
            let r: [V; 6] = std::array::from_fn(|c| dmeasured[c] - s.dpred[c]);
            let z: [V; 6] = std::array::from_fn(|c| r[c] * p.inv_sigma[c]);
            let use_threshold = lane_mask(|l| watching.0[l] && p.rule[l] == Rule::Threshold as u32);
            for c in 0..6 {
                let over = z[c].abs().gt(p.lambda);
                let next = over.select(s.counts[c] + one, V::zero());
                s.counts[c] = use_threshold.select(next, s.counts[c]);
                first_fire(&mut fired, use_threshold.and(s.counts[c].ge(p.h)), channel_joint(c));
            }
            if any_cusum {
                let use_cusum = lane_mask(|l| watching.0[l] && p.rule[l] == Rule::Cusum as u32);
                for c in 0..6 {
                    let g = (s.cusum[c] + z[c].abs() - p.cusum_drift).max(V::zero());
                    s.cusum[c] = use_cusum.select(g, s.cusum[c]);
                    first_fire(&mut fired, use_cusum.and(s.cusum[c].gt(p.cusum_threshold)), channel_joint(c));
                }
            }
            if let Some(cls) = classifier {
                let use_cls = lane_mask(|l| watching.0[l] && p.rule[l] == Rule::Classifier as u32);
                let mut scores = [V::zero(); 4];
                cls.forward(&z, &mut scores);
                for l in 0..LANES {
                    if !use_cls.0[l] {
                        continue;
                    }
                    let mut best = 0;
                    for c in 1..4 {
                        if scores[c].0[l] > scores[best].0[l] {
                            best = c;
                        }
                    }
                    for c in 1..4 {
                        let n = if best == c { s.counts[c].0[l] + 1.0 } else { 0.0 };
                        s.counts[c].0[l] = n;
                        if fired[l] == 0 && n >= p.h.0[l] {
                            fired[l] = c as u32;
                        }
                    }
                }
            }
        }
        for l in 0..LANES {
            if fired[l] != 0 {
                s.alarm_step[l] = k;
                s.alarm_joint[l] = fired[l];
            }
            let fault_free_end = if p.kind[l] == FaultKind::None as u32 { u32::MAX } else { p.onset_step[l] };
            if watching.0[l] && k < fault_free_end {
                s.exposure.0[l] += 1.0;
            }
        }

        // 5–6. Switching and the TDC (e = −δq_m, ė = −δq̇_m).
        let tracking = lane_mask(|l| (0..3).any(|j| dqm[j].0[l].abs() > p.alpha.0[l]));
        let switch_now = lane_mask(|l| {
            let alarm = fired[l] != 0;
            match SwitchRule::from_u32(p.switching[l]) {
                SwitchRule::Detector => alarm,
                SwitchRule::Tracking => tracking.0[l],
                SwitchRule::Either => alarm || tracking.0[l],
                SwitchRule::Never => false,
            }
        });
        for l in 0..LANES {
            if switch_now.0[l] && s.alive.0[l] && s.switch_step[l] == NONE {
                s.switch_step[l] = k;
            }
        }
        s.switched = s.switched.or(switch_now);
        let acc_corr = gather3(&|t| t.acc_corr[ku]);
        let mut tau = [V::zero(); 3];
        for j in 0..3 {
            let gain = s.switched.select(p.k2[j], p.k1[j]);
            let e = -dqm[j];
            let ed = -dqdm[j];
            let sv = ed + p.kd[j] * e;
            let sign = sv.ge(V::zero()).select(one, -one);
            let sat = (sv * p.inv_phi).max(-one).min(one);
            let sw = p.sat.select(sat, sign);
            let desired = rqdd[j] + p.kd[j] * ed + gain * sw;
            let base = if k < 2 {
                g_nom[j]
            } else {
                let qdd_est = (dqm[j] - s.dqm_prev[j] * 2.0 + s.dqm_prev2[j]) / (ts * ts) + acc_corr[j];
                s.tau_prev[j] - p.mbar[j] * qdd_est
            };
            let lim = p.torque_limit[j];
            tau[j] = (base + p.mbar[j] * desired).max(-lim).min(lim);
            let live = s.alive;
            s.tau_sq[j] += live.select(tau[j] * tau[j], V::zero());
            s.tau_peak[j] = live.select(s.tau_peak[j].max(tau[j].abs()), s.tau_peak[j]);
            if k >= 1 {
                s.tau_tv[j] += live.select((tau[j] - s.tau_prev[j]).abs(), V::zero());
            }
        }
        let merr = errors(&p, &rq, &dqm);
        for i in 0..4 {
            s.meas_sq[i] += in_post.select(merr[i] * merr[i], V::zero());
        }

        // 7. Prediction for k + 1, kept relative to the reference at k + 1.
        let mut dstate = dmeasured;
        if any_parallel && k >= 1 {
            let free = lane_mask(|l| p.parallel.0[l] && k % p.window[l] != 0);
            for c in 0..6 {
                dstate[c] = free.select(s.dpred[c], dmeasured[c]);
            }
        }
        let refs6 = [rq[0], rq[1], rq[2], rqd[0], rqd[1], rqd[2]];
        let lo = gather3(&|t| t.q_lo[ku]);
        let inc: [V; 6] = if one_track {
            tracks[0].inc[ku].map(V::splat)
        } else {
            std::array::from_fn(|c| V::from_fn(|l| tracks[l].inc[ku][c]))
        };
        let x: [V; 9] = std::array::from_fn(|i| if i < 6 { refs6[i] + dstate[i] } else { tau[i - 6] });
        let mut y = [V::zero(); 6];
        net.forward(&x, &mut y);
        for c in 0..6 {
            s.dpred[c] = if *increment {
                dstate[c] + y[c] - inc[c]
            } else {
                let below = if c < 3 { lo[c] } else { V::zero() };
                ((y[c] - refs6[c]) - below) - inc[c]
            };
        }

        // 8. Actuator fault, then RK4 on the deviation with the torque held.
        let mut applied = tau;
        for j in 0..3 {
            let loe = lane_mask(|l| {
                active.0[l] && p.kind[l] == FaultKind::LossOfEffectiveness as u32 && p.joint_mask[l] & (1 << j) != 0
            });
            applied[j] = loe.select(tau[j] * (one - p.magnitude), tau[j]);
        }
        let h = ts / ctx.substeps as f32;
        for i in 0..ctx.substeps as usize {
            let row = ku * per_step + 2 * i;
            let (r0, r1, r2) = (fine(row), fine(row + 1), fine(row + 2));
            let t0 = t + i as f32 * h;
            let (q, qd) = (s.dq, s.dqd);
            let a1 = deviation_accel(&p, &r0, &q, &qd, &applied, t0, disturbed);
            let (q2, qd2) = (add3(&q, &qd, 0.5 * h), add3(&qd, &a1, 0.5 * h));
            let a2 = deviation_accel(&p, &r1, &q2, &qd2, &applied, t0 + 0.5 * h, disturbed);
            let (q3, qd3) = (add3(&q, &qd2, 0.5 * h), add3(&qd, &a2, 0.5 * h));
            let a3 = deviation_accel(&p, &r1, &q3, &qd3, &applied, t0 + 0.5 * h, disturbed);
            let (q4, qd4) = (add3(&q, &qd3, h), add3(&qd, &a3, h));
            let a4 = deviation_accel(&p, &r2, &q4, &qd4, &applied, t0 + h, disturbed);
            for j in 0..3 {
                s.dq[j] = q[j] + (qd[j] + qd2[j] * 2.0 + qd3[j] * 2.0 + qd4[j]) * (h / 6.0);
                s.dqd[j] = qd[j] + (a1[j] + a2[j] * 2.0 + a3[j] * 2.0 + a4[j]) * (h / 6.0);
            }
        }
        s.tau_prev = tau;
        // Each δq_m stays relative to its own step's reference; the
        // corrections vel_corr and acc_corr carry the reference's differences.
        s.dqm_prev2 = s.dqm_prev;
        s.dqm_prev = dqm;
    }
    (0..LANES)
        .map(|l| {
            let w = |n: V, sq: &[V; 4], max: Option<&[V; 4]>| Window {
                n: n.0[l] as u32,
                sq: std::array::from_fn(|i| sq[i].0[l] as Real),
                max: std::array::from_fn(|i| max.map_or(0.0, |m| m[i].0[l] as Real)),
            };
            let acc = Accumulated {
                alarm: (s.alarm_step[l] != NONE).then(|| Alarm { step: s.alarm_step[l], joint: s.alarm_joint[l] }),
                switch_step: (s.switch_step[l] != NONE).then_some(s.switch_step[l]),
                diverged_step: (s.diverged_step[l] != NONE).then_some(s.diverged_step[l]),
                pre: w(s.pre_n, &s.pre_sq, None),
                post: w(s.post_n, &s.post_sq, Some(&s.post_max)),
                meas_post: w(s.post_n, &s.meas_sq, None),
                tau_sq: std::array::from_fn(|j| s.tau_sq[j].0[l] as Real),
                tau_peak: std::array::from_fn(|j| s.tau_peak[j].0[l] as Real),
                tau_tv: std::array::from_fn(|j| s.tau_tv[j].0[l] as Real),
                exposure_steps: s.exposure.0[l] as u32,
            };
            finish(&block[l], ctx.steps, ctx.ts as Real, &acc)
        })
        .collect()
}

/// Runs instances through the f32 engine in parallel (rayon), returning the
/// outcomes in instance order. `progress` gets the count after each block.
pub fn run_batch32(instances: &[Instance], ctx: &Context, progress: &(dyn Fn(usize) + Sync)) -> Vec<Outcome> {
    use rayon::prelude::*;
    let ctx32 = Context32::new(ctx);
    // Blocks share a predictor and a classifier; keep instance order within groups.
    let mut order: Vec<usize> = (0..instances.len()).collect();
    order.sort_by_key(|&i| (instances[i].predictor, instances[i].classifier, i));
    let mut blocks: Vec<Vec<usize>> = Vec::new();
    for &i in &order {
        let key = (instances[i].predictor, instances[i].classifier);
        match blocks.last_mut() {
            Some(b) if b.len() < LANES && (instances[b[0]].predictor, instances[b[0]].classifier) == key => b.push(i),
            _ => blocks.push(vec![i]),
        }
    }
    let results: Vec<(Vec<usize>, Vec<Outcome>)> = blocks
        .into_par_iter()
        .map(|members| {
            // Pad a short block with copies of its last instance; their outcomes are dropped.
            let block: [Instance; LANES] = std::array::from_fn(|l| instances[members[l.min(members.len() - 1)]]);
            let mut out = simulate_block_dispatch(&block, &ctx32);
            out.truncate(members.len());
            progress(members.len());
            (members, out)
        })
        .collect();
    let mut slots: Vec<Option<Outcome>> = vec![None; instances.len()];
    for (members, outs) in results {
        for (i, o) in members.into_iter().zip(outs) {
            slots[i] = Some(o);
        }
    }
    slots.into_iter().map(|o| o.expect("every instance ran")).collect()
}

/// Runs the block with the widest vector instructions this CPU has. The
/// arithmetic is identical on every path (no FMA), only the width differs.
fn simulate_block_dispatch(block: &[Instance; LANES], ctx: &Context32) -> Vec<Outcome> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F, checked just above.
            return unsafe { simulate_block_avx512(block, ctx) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { simulate_block_avx2(block, ctx) };
        }
    }
    simulate_block(block, ctx)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2")]
unsafe fn simulate_block_avx512(block: &[Instance; LANES], ctx: &Context32) -> Vec<Outcome> {
    simulate_block(block, ctx)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn simulate_block_avx2(block: &[Instance; LANES], ctx: &Context32) -> Vec<Outcome> {
    simulate_block(block, ctx)
}
