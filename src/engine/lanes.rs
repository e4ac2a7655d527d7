//! The f32 lanes engine: the step of the f64 reference
//! ([`super::reference`]) for [`LANES`] instances at a time,
//! structure-of-arrays, in single precision. It is the CPU mirror of the GPU
//! shader: the same stages, in the same order, with the same operations
//! (docs/ARCHITECTURE.md has the stage table); the f64 engine stays the
//! accuracy reference. Parity is held by tests to docs/MODEL.md §13.
//!
//! Lanes of one block share the predictor and classifier (instances are
//! grouped by them); everything else is per lane. Per-lane choices (fault
//! kind, control law, rule, switching) are computed for all lanes and
//! selected, so the code has no per-lane branches in the arithmetic.

use super::lane_eval::Evals;
use super::layout::{LaneParams, LaneState, NO_STEP, Params32, State32, StepRow32, from_lanes, to_lanes};
use super::simd::{LANES, M, V, normal_lanes, sin_cos, tanh};
use super::tables::{Mlp32, Net32, Tables32};
use crate::model::controller::SwitchRule;
use crate::model::detector::{Rule, channel_joint};
use crate::model::faults::FaultKind;
use crate::model::instance::{Context, DIVERGENCE_LIMIT, Instance, Outcome};
use crate::model::rng;
use crate::model::stages;
use crate::model::stages::control;
use crate::model::stages::integrate::{Dynamics, coriolis, rk4, solve_mass};
use crate::model::stages::rule::{class_run, cusum_fires, cusum_sum, run_fires, threshold_run};

/// u32 words per lane.
type U = [u32; LANES];

#[inline(always)]
fn lane_mask(f: impl Fn(usize) -> bool) -> M {
    M(std::array::from_fn(f))
}

#[inline(always)]
fn mask(words: &U) -> M {
    lane_mask(|l| words[l] != 0)
}

/// Lane-wise forward pass: `x` raw inputs, `out` de-normalised outputs.
#[inline(always)]
fn forward(m: &Mlp32, x: &[V], out: &mut [V]) {
    let mut xn = [V::zero(); 16];
    for i in 0..m.inputs {
        xn[i] = (x[i] - m.in_mean[i]) * m.in_inv_std[i];
    }
    let mut h = [V::zero(); crate::model::mlp::MAX_HIDDEN];
    for j in 0..m.hidden {
        let row = &m.w1[j * m.inputs..(j + 1) * m.inputs];
        let mut acc = V::splat(m.b1[j]);
        for i in 0..m.inputs {
            acc += xn[i] * row[i];
        }
        h[j] = tanh(acc);
    }
    for o in 0..m.outputs {
        let row = &m.w2[o * m.hidden..(o + 1) * m.hidden];
        let mut acc = V::splat(m.b2[o]);
        for j in 0..m.hidden {
            acc += h[j] * row[j];
        }
        out[o] = acc * m.out_std[o] + m.out_mean[o];
    }
}

/// What every stage of one block reads: its constants, its paths, its nets,
/// and flags that let a stage skip work no lane needs.
struct Block<'a> {
    p: LaneParams,
    tables: &'a Tables32,
    one_path: bool,
    net: &'a Net32,
    classifier: Option<&'a Mlp32>,
    any_noise: bool,
    /// Some lane reads an encoder (resolution > 0).
    any_encoder: bool,
    any_fault_noise: bool,
    disturbed: bool,
    any_cusum: bool,
    any_parallel: bool,
    any_iid: bool,
    /// Each lane's switching rule, as the model's enum (an exhaustive match).
    switching: [SwitchRule; LANES],
    /// Per-lane constants as masks, formed once per block: the sat law, the
    /// i.i.d. null model.
    sat: M,
    iid: M,
}

impl Block<'_> {
    /// A per-step reference value, lane-wise; a broadcast when the block
    /// shares one path.
    #[inline(always)]
    fn gather<const N: usize>(&self, k: u32, f: impl Fn(&StepRow32) -> [f32; N]) -> [V; N] {
        if self.one_path {
            f(self.tables.row(self.p.trajectory[0], k)).map(V::splat)
        } else {
            let rows: [[f32; N]; LANES] = std::array::from_fn(|l| f(self.tables.row(self.p.trajectory[l], k)));
            std::array::from_fn(|j| V::from_fn(|l| rows[l][j]))
        }
    }

    /// Row `i` of the RK4 stage table, lane-wise.
    #[inline(always)]
    fn fine(&self, i: usize) -> [V; 9] {
        if self.one_path {
            self.tables.fine_row(self.p.trajectory[0], i).map(V::splat)
        } else {
            std::array::from_fn(|c| V::from_fn(|l| self.tables.fine_row(self.p.trajectory[l], i)[c]))
        }
    }
}

/// The reference at step k, lane-wise.
struct Ref {
    q: [V; 3],
    qd: [V; 3],
    qdd: [V; 3],
}

/// |q_ref − q| per joint and |FK(q_ref) − FK(q)| for q = q_ref + d, with the
/// task-space difference from cos(a + d) − cos a = −2 sin(a + d/2) sin(d/2)
/// (and its sine twin), so a small d is not lost against a large a.
#[inline(always)]
fn errors(p: &LaneParams, q_ref: &[V; 3], d: &[V; 3]) -> [V; 4] {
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
fn accel(p: &LaneParams, q: &[V; 3], qd: &[V; 3], tau: &[V; 3], t: f32, disturbed: bool) -> [V; 3] {
    let (s2, c2) = sin_cos(q[1]);
    let m11 = p.m_a + p.beta * c2 * 2.0;
    let m12 = p.m_c + p.beta * c2;
    let m22 = p.m_c;
    let cor = coriolis(p.beta * s2, qd);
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
    solve_mass(m11, m12, m22, p.m33, &r)
}

/// δq̈ = q̈(q_ref + δq, q̇_ref + δq̇, τ) − q̈_ref for one RK4 stage, with
/// `r` the reference (q, q̇, q̈) at the stage time.
#[inline(always)]
fn deviation_accel(
    p: &LaneParams,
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

/// The deviation's dynamics over one RK4 substep: the reference (q, q̇, q̈)
/// at its start, midpoint and end, and the held torque.
struct Deviation<'a> {
    p: &'a LaneParams,
    nodes: [&'a [V; 9]; 3],
    tau: &'a [V; 3],
    disturbed: bool,
}

impl Dynamics<V> for Deviation<'_> {
    #[inline(always)]
    fn accel(&self, node: usize, t: f32, dq: &[V; 3], dqd: &[V; 3]) -> [V; 3] {
        deviation_accel(self.p, self.nodes[node], dq, dqd, self.tau, t, self.disturbed)
    }
}

/// Records `joint` as the alarm of each lane where `when` holds and no
/// lower channel fired at this step.
#[inline(always)]
fn first_fire(fired: &mut U, when: M, joint: u32) {
    for l in 0..LANES {
        if when.0[l] && fired[l] == 0 {
            fired[l] = joint;
        }
    }
}

/// Stage 1, errors: the divergence check on the true state at t_k, then the
/// true-error windows. Returns the lanes in the post-fault window, or None
/// once every lane has stopped.
#[inline(always)]
fn errors_stage(b: &Block, s: &mut LaneState, k: u32, r: &Ref) -> Option<M> {
    let p = &b.p;
    let err = errors(p, &r.q, &s.dq);
    let bad = lane_mask(|l| {
        let finite = s.dq.iter().chain(s.dqd.iter()).all(|v| v.0[l].is_finite());
        !finite || (0..3).any(|j| !(err[j].0[l] <= DIVERGENCE_LIMIT[j] as f32))
    });
    for l in 0..LANES {
        if s.alive[l] != 0 && bad.0[l] {
            s.diverged_step[l] = k;
            s.alive[l] = 0;
        }
    }
    let alive = mask(&s.alive);
    if !alive.any() {
        return None;
    }
    let in_pre = lane_mask(|l| alive.0[l] && k >= p.arm_step[l] && k < p.onset_step[l]);
    let in_post = lane_mask(|l| alive.0[l] && k >= p.onset_step[l]);
    let one = V::splat(1.0);
    s.pre_n += in_pre.select(one, V::zero());
    s.post_n += in_post.select(one, V::zero());
    for i in 0..4 {
        let sq = err[i] * err[i];
        s.pre_sq[i] += in_pre.select(sq, V::zero());
        s.post_sq[i] += in_post.select(sq, V::zero());
        s.post_max[i] = in_post.select(s.post_max[i].max(err[i]), s.post_max[i]);
    }
    Some(in_post)
}

/// (δq_m, δq̇_m) of one step, lane-wise.
struct Measured {
    dqm: [V; 3],
    dqdm: [V; 3],
}

impl Measured {
    /// The residual generator's six channels (q1, q2, q3, q̇1, q̇2, q̇3).
    #[inline(always)]
    fn channels(&self) -> [V; 6] {
        [self.dqm[0], self.dqm[1], self.dqm[2], self.dqdm[0], self.dqdm[1], self.dqdm[2]]
    }
}

/// Stage 2, measure: δq_m = q_m − q_ref,k with noise and the sensor fault,
/// and the backward-difference velocity δq̇_m.
#[inline(always)]
fn measure(b: &Block, s: &mut LaneState, k: u32, seed: u64, ts: f32) -> Measured {
    let p = &b.p;
    let t = k as f32 * ts;
    let active = lane_mask(|l| p.kind[l] != FaultKind::None as u32 && k >= p.onset_step[l]);
    let mut dqm = s.dq;
    for j in 0..3 {
        if b.any_noise {
            let n = normal_lanes(seed, &p.rng_key, k, rng::MEAS_NOISE + j as u32);
            dqm[j] += p.noise_sigma[j] * n;
        }
        let hit = lane_mask(|l| active.0[l] && p.joint_mask[l] & (1 << j) != 0);
        let is = |kind: FaultKind| lane_mask(|l| hit.0[l] && p.kind[l] == kind as u32);
        dqm[j] = is(FaultKind::Bias).select(dqm[j] + p.magnitude, dqm[j]);
        dqm[j] = is(FaultKind::Drift).select(dqm[j] + p.magnitude * (V::splat(t) - p.onset), dqm[j]);
        if b.any_fault_noise {
            let n = normal_lanes(seed, &p.rng_key, k, rng::FAULT_NOISE + j as u32);
            dqm[j] = is(FaultKind::Noise).select(dqm[j] + p.magnitude * n, dqm[j]);
        }
    }
    if b.any_encoder {
        encoder(b, k, &mut dqm);
    }
    let stuck = lane_mask(|l| active.0[l] && p.kind[l] == FaultKind::Stuck as u32);
    if stuck.any() {
        for l in (0..LANES).filter(|&l| stuck.0[l]) {
            if s.frozen_step[l] == NO_STEP {
                // Frozen at q_m,k_f−1; with k_f = 0 at the fault-free q_m,0.
                let (src, step) = if k == 0 { (dqm, 0) } else { (s.dqm_prev, k - 1) };
                for j in 0..3 {
                    s.frozen[j].0[l] = src[j].0[l];
                }
                s.frozen_step[l] = step;
            }
            let (frozen, now) = (b.tables.row(p.trajectory[l], s.frozen_step[l]), b.tables.row(p.trajectory[l], k));
            for j in (0..3).filter(|&j| p.joint_mask[l] & (1 << j) != 0) {
                // q_m = q_m,frozen: relative to this step's reference.
                let shift = (frozen.q_hi[j] - now.q_hi[j]) + (frozen.q_lo[j] - now.q_lo[j]);
                dqm[j].0[l] = s.frozen[j].0[l] + shift;
            }
        }
    }
    let vel_corr = b.gather(k, |r| r.vel_corr);
    let dqdm: [V; 3] = if k == 0 { s.dqd } else { [0, 1, 2].map(|j| (dqm[j] - s.dqm_prev[j]) / ts - vel_corr[j]) };
    Measured { dqm, dqdm }
}

/// The encoder's reading (docs/MODEL.md §12.3): with a = q_hi + δq_m,
/// c = floor(a · f32(1/r) + ½) and δq_m = (c · r − q_hi) − q_lo, on the lanes
/// and joints with r > 0.
#[inline(always)]
fn encoder(b: &Block, k: u32, dqm: &mut [V; 3]) {
    let p = &b.p;
    let (q_hi, q_lo) = (b.gather(k, |r| r.q_hi), b.gather(k, |r| r.q_lo));
    for j in 0..3 {
        let count = ((q_hi[j] + dqm[j]) * p.inv_resolution[j] + V::splat(0.5)).map(f32::floor);
        let read = (count * p.resolution[j] - q_hi[j]) - q_lo[j];
        let on = lane_mask(|l| p.resolution[j].0[l] > 0.0);
        dqm[j] = on.select(read, dqm[j]);
    }
}

/// Stage 3, decide: the residual r_k and the decision rule on z = r/σ̂_r,
/// then the fault-free exposure. Returns the joint each lane's alarm names
/// at this step (0: none).
#[inline(always)]
fn decide(b: &Block, s: &mut LaneState, k: u32, seed: u64, dmeasured: &[V; 6], evals: &mut Evals) -> U {
    let p = &b.p;
    let one = V::splat(1.0);
    let armed = lane_mask(|l| s.alive[l] != 0 && k >= 1 && k >= p.arm_step[l]);
    let watching = lane_mask(|l| armed.0[l] && s.alarm_step[l] == NO_STEP);
    // Lanes whose evaluated settings still wait for an alarm (`[evaluate]`).
    let evaluating = lane_mask(|l| armed.0[l] && evals.waiting(l));
    let fault_free_end = |l: usize| if p.kind[l] == FaultKind::None as u32 { u32::MAX } else { p.onset_step[l] };
    // The residual's consistency is measured on every armed fault-free step.
    let consistent = lane_mask(|l| armed.0[l] && k < fault_free_end(l));
    let mut fired = [0u32; LANES];
    if k >= 1 && (watching.any() || evaluating.any() || consistent.any()) {
        let r: [V; 6] = std::array::from_fn(|c| dmeasured[c] - s.dpred[c]);
        let mut z: [V; 6] = std::array::from_fn(|c| r[c] * p.inv_sigma[c]);
        if b.any_iid {
            // The null model: z i.i.d. N(0, 1).
            let iid = b.iid;
            for c in 0..6 {
                z[c] = iid.select(normal_lanes(seed, &p.rng_key, k, rng::IID_RESIDUAL + c as u32), z[c]);
            }
        }
        let use_threshold = lane_mask(|l| watching.0[l] && p.rule[l] == Rule::Threshold as u32);
        for c in 0..6 {
            s.counts[c] = use_threshold.select(threshold_run(s.counts[c], z[c], p.lambda), s.counts[c]);
            first_fire(&mut fired, use_threshold.and(run_fires(s.counts[c], p.h)), channel_joint(c));
        }
        if b.any_cusum {
            let use_cusum = lane_mask(|l| watching.0[l] && p.rule[l] == Rule::Cusum as u32);
            for c in 0..6 {
                s.cusum[c] = use_cusum.select(cusum_sum(s.cusum[c], z[c], p.cusum_drift), s.cusum[c]);
                first_fire(&mut fired, use_cusum.and(cusum_fires(s.cusum[c], p.cusum_threshold)), channel_joint(c));
            }
        }
        let mut classes = [0usize; LANES];
        if let Some(cls) = b.classifier {
            let use_cls = lane_mask(|l| watching.0[l] && p.rule[l] == Rule::Classifier as u32);
            let mut scores = [V::zero(); 4];
            forward(cls, &z, &mut scores);
            for l in 0..LANES {
                for c in 1..4 {
                    if scores[c].0[l] > scores[classes[l]].0[l] {
                        classes[l] = c;
                    }
                }
            }
            for l in (0..LANES).filter(|&l| use_cls.0[l]) {
                for c in 1..4 {
                    let n = class_run(s.counts[c].0[l], classes[l] == c);
                    s.counts[c].0[l] = n;
                    if fired[l] == 0 && run_fires(n, p.h.0[l]) {
                        fired[l] = c as u32;
                    }
                }
            }
        }
        if evaluating.any() {
            evals.feed(k, evaluating, &z, &classes);
        }
        if consistent.any() {
            let lagged = lane_mask(|l| consistent.0[l] && s.z_n.0[l] > 0.0);
            for c in 0..6 {
                s.z_sum[c] = consistent.select(s.z_sum[c] + z[c], s.z_sum[c]);
                s.z_sq[c] = consistent.select(s.z_sq[c] + z[c] * z[c], s.z_sq[c]);
                s.z_lag[c] = lagged.select(s.z_lag[c] + z[c] * s.z_prev[c], s.z_lag[c]);
                s.z_prev[c] = consistent.select(z[c], s.z_prev[c]);
            }
            s.z_n = consistent.select(s.z_n + one, s.z_n);
        }
    }
    for l in 0..LANES {
        if fired[l] != 0 {
            s.alarm_step[l] = k;
            s.alarm_joint[l] = fired[l];
        }
        if watching.0[l] && k < fault_free_end(l) {
            s.exposure.0[l] += 1.0;
        }
    }
    fired
}

/// Stage 4, switch: whether each lane's rule switches to K2 now; latches.
#[inline(always)]
fn switch_gain(b: &Block, s: &mut LaneState, k: u32, dqm: &[V; 3], fired: &U) {
    let p = &b.p;
    // |δq_m| = |e|: the tracking rule reads the measured error either way.
    let tracking = stages::switch::tracking(dqm, p.alpha);
    let switch_now = lane_mask(|l| b.switching[l].fires(fired[l] != 0, tracking.0[l], k >= p.oracle_step[l]));
    for l in (0..LANES).filter(|&l| switch_now.0[l]) {
        if s.alive[l] != 0 && s.switch_step[l] == NO_STEP {
            s.switch_step[l] = k;
        }
        s.switched[l] = 1;
    }
}

/// Stage 5, control: τ_k of the switched TDC (e = −δq_m, ė = −δq̇_m),
/// clamped, with the torque and measured-error accumulators.
#[inline(always)]
fn control(b: &Block, s: &mut LaneState, k: u32, ts: f32, r: &Ref, m: &Measured, in_post: M) -> [V; 3] {
    let (dqm, dqdm) = (&m.dqm, &m.dqdm);
    let p = &b.p;
    let g_nom = [V::zero(), V::zero(), p.gravity_nominal];
    let acc_corr = b.gather(k, |r| r.acc_corr);
    let (switched, sat_law, live) = (mask(&s.switched), b.sat, mask(&s.alive));
    let mut tau = [V::zero(); 3];
    for j in 0..3 {
        let gain = switched.select(p.k2[j], p.k1[j]);
        let (e, ed) = (-dqm[j], -dqdm[j]);
        let sv = control::sliding(e, ed, p.kd[j]);
        let sw = sat_law.select(control::sat(sv * p.inv_phi), control::sign(sv));
        let desired = control::desired(r.qdd[j], p.kd[j], ed, gain, sw);
        let base = match k < 2 {
            true => g_nom[j],
            false => {
                let qdd_est = control::second_difference(dqm[j], s.dqm_prev[j], s.dqm_prev2[j], ts * ts);
                control::delayed(s.tau_prev[j], p.mbar[j], qdd_est + acc_corr[j])
            }
        };
        tau[j] = control::torque(base, p.mbar[j], desired, p.torque_limit[j]);
        s.tau_sq[j] += live.select(tau[j] * tau[j], V::zero());
        s.tau_peak[j] = live.select(s.tau_peak[j].max(tau[j].abs()), s.tau_peak[j]);
        if k >= 1 {
            s.tau_tv[j] += live.select((tau[j] - s.tau_prev[j]).abs(), V::zero());
        }
    }
    let merr = errors(p, &r.q, dqm);
    for i in 0..4 {
        s.meas_sq[i] += in_post.select(merr[i] * merr[i], V::zero());
    }
    tau
}

/// Stage 6, predict: the residual generator's (q, q̇) for k + 1, kept
/// relative to the reference at k + 1.
#[inline(always)]
fn predict(b: &Block, s: &mut LaneState, k: u32, r: &Ref, dmeasured: &[V; 6], tau: &[V; 3]) {
    let p = &b.p;
    let mut dstate = *dmeasured;
    if b.any_parallel && k >= 1 {
        let free = lane_mask(|l| p.parallel[l] != 0 && !k.is_multiple_of(p.window[l]));
        for c in 0..6 {
            dstate[c] = free.select(s.dpred[c], dmeasured[c]);
        }
    }
    let refs6 = [r.q[0], r.q[1], r.q[2], r.qd[0], r.qd[1], r.qd[2]];
    let lo = b.gather(k, |r| r.q_lo);
    let inc = b.gather(k, |r| r.inc);
    let x: [V; 9] = std::array::from_fn(|i| if i < 6 { refs6[i] + dstate[i] } else { tau[i - 6] });
    let mut y = [V::zero(); 6];
    forward(&b.net.mlp, &x, &mut y);
    for c in 0..6 {
        s.dpred[c] = if b.net.increment {
            dstate[c] + y[c] - inc[c]
        } else {
            let below = if c < 3 { lo[c] } else { V::zero() };
            ((y[c] - refs6[c]) - below) - inc[c]
        };
    }
}

/// Stage 7, integrate: the actuator fault, then RK4 on the deviation over
/// [t_k, t_k+1] with the torque held; then the histories move one step.
#[inline(always)]
fn integrate(b: &Block, s: &mut LaneState, k: u32, ts: f32, substeps: u32, dqm: &[V; 3], tau: &[V; 3]) {
    let p = &b.p;
    let one = V::splat(1.0);
    let t = k as f32 * ts;
    let mut applied = *tau;
    for j in 0..3 {
        let loe = lane_mask(|l| {
            p.kind[l] == FaultKind::LossOfEffectiveness as u32
                && k >= p.onset_step[l]
                && p.joint_mask[l] & (1 << j) != 0
        });
        applied[j] = loe.select(tau[j] * (one - p.magnitude), tau[j]);
    }
    let h = ts / substeps as f32;
    let per_step = 2 * substeps as usize;
    for i in 0..substeps as usize {
        let row = k as usize * per_step + 2 * i;
        let (r0, r1, r2) = (b.fine(row), b.fine(row + 1), b.fine(row + 2));
        let arm = Deviation { p, nodes: [&r0, &r1, &r2], tau: &applied, disturbed: b.disturbed };
        (s.dq, s.dqd) = rk4(s.dq, s.dqd, t + i as f32 * h, h, &arm);
    }
    s.tau_prev = *tau;
    // Each δq_m stays relative to its own step's reference; the
    // corrections vel_corr and acc_corr carry the reference's differences.
    s.dqm_prev2 = s.dqm_prev;
    s.dqm_prev = *dqm;
}

/// Simulates one block of LANES instances (all with the same predictor and
/// classifier) and returns each lane's final state. Inlined into each
/// target-feature wrapper so every one gets its own vector code.
#[inline(always)]
fn simulate_block<C: StageClock>(
    block: &[Instance; LANES],
    tables: &Tables32,
    evals: &mut Evals,
    clock: &mut C,
) -> [State32; LANES] {
    let params: [Params32; LANES] = std::array::from_fn(|l| Params32::from_instance(&block[l]));
    let p: LaneParams = to_lanes(&params);
    let b = Block {
        tables,
        one_path: p.trajectory.iter().all(|&t| t == p.trajectory[0]),
        net: &tables.predictors[block[0].predictor as usize],
        classifier: block[0].classifier.map(|c| &tables.classifiers[c as usize]),
        any_noise: p.noise_sigma.iter().any(|s| s.0.iter().any(|&x| x > 0.0)),
        any_encoder: p.resolution.iter().any(|r| r.0.iter().any(|&x| x > 0.0)),
        any_fault_noise: p.kind.contains(&(FaultKind::Noise as u32)),
        disturbed: params.iter().any(Params32::disturbed),
        any_cusum: p.rule.contains(&(Rule::Cusum as u32)),
        any_parallel: p.parallel.iter().any(|&x| x != 0),
        any_iid: p.iid.iter().any(|&x| x != 0),
        switching: std::array::from_fn(|l| block[l].gains.switching),
        sat: mask(&p.sat),
        iid: mask(&p.iid),
        p,
    };
    let initial: [State32; LANES] = std::array::from_fn(|l| {
        let qd0 = tables.row(params[l].trajectory, 0).qd;
        State32::initial(&params[l], qd0)
    });
    let mut s: LaneState = to_lanes(&initial);
    let (ts, seed) = (tables.ts, tables.seed);

    for k in 0..tables.steps {
        clock.start();
        let [q, qd, qdd] = [b.gather(k, |r| r.q_hi), b.gather(k, |r| r.qd), b.gather(k, |r| r.qdd)];
        let r = Ref { q, qd, qdd };
        clock.mark(0);
        let Some(in_post) = errors_stage(&b, &mut s, k, &r) else { break };
        clock.mark(1);
        let m = measure(&b, &mut s, k, seed, ts);
        let dm = m.channels();
        clock.mark(2);
        let fired = decide(&b, &mut s, k, seed, &dm, evals);
        clock.mark(3);
        switch_gain(&b, &mut s, k, &m.dqm, &fired);
        clock.mark(4);
        let tau = control(&b, &mut s, k, ts, &r, &m, in_post);
        clock.mark(5);
        predict(&b, &mut s, k, &r, &dm, &tau);
        clock.mark(6);
        integrate(&b, &mut s, k, ts, tables.substeps, &m.dqm, &tau);
        clock.mark(7);
    }
    from_lanes(&s)
}

/// The names of the step's parts a [`StageClock`] tells apart: the
/// reference rows' gather, then the seven stages.
pub const STAGE_NAMES: [&str; 8] =
    ["reference", "errors", "measure", "decide", "switch", "control", "predict", "integrate"];

/// What the driver tells about each step's stages as it runs them: nothing
/// in a run ([`NoClock`], which compiles away), timestamps when profiling
/// ([`stage_shares`]).
trait StageClock {
    /// A step begins.
    fn start(&mut self);
    /// Part `part` of [`STAGE_NAMES`] has ended.
    fn mark(&mut self, part: usize);
}

struct NoClock;

impl StageClock for NoClock {
    #[inline(always)]
    fn start(&mut self) {}
    #[inline(always)]
    fn mark(&mut self, _: usize) {}
}

/// Ticks of a counter spent in each part, the counter read at each mark.
struct TickClock {
    last: u64,
    ticks: [u64; 8],
    steps: u64,
}

impl StageClock for TickClock {
    #[inline(always)]
    fn start(&mut self) {
        self.steps += 1;
        self.last = ticks();
    }
    #[inline(always)]
    fn mark(&mut self, part: usize) {
        let now = ticks();
        self.ticks[part] += now.wrapping_sub(self.last);
        self.last = now;
    }
}

/// A cheap monotone counter: the time-stamp counter on x86-64 (a few
/// nanoseconds to read), nanoseconds elsewhere.
#[inline(always)]
fn ticks() -> u64 {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: RDTSC exists on every x86-64 processor.
        unsafe { core::arch::x86_64::_rdtsc() }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        use std::sync::OnceLock;
        static START: OnceLock<std::time::Instant> = OnceLock::new();
        START.get_or_init(std::time::Instant::now).elapsed().as_nanos() as u64
    }
}

/// Each part's share of the f32 step ([`STAGE_NAMES`], summing to 1) on
/// `instances`, one block after another on this thread with the widest
/// instructions this CPU has: the counter is read between the parts, and
/// the cost of a read (measured here) is taken off each part.
pub fn stage_shares(instances: &[Instance], tables: &Tables32) -> [f64; 8] {
    let mut clock = TickClock { last: 0, ticks: [0; 8], steps: 0 };
    for (_, members) in super::groups_by_nets(instances, LANES) {
        let block: [Instance; LANES] = std::array::from_fn(|l| instances[members[l.min(members.len() - 1)]]);
        let mut evals = Evals::new(tables.evaluate.as_ref(), &block);
        simulate_block_clocked(Isa::best(), &block, tables, &mut evals, &mut clock);
    }
    // A read's own cost, from back-to-back reads.
    let mut probe = TickClock { last: 0, ticks: [0; 8], steps: 0 };
    probe.start();
    for _ in 0..100_000 {
        probe.mark(0);
    }
    let read = probe.ticks[0] as f64 / 100_000.0;
    let net: Vec<f64> = clock.ticks.iter().map(|&t| (t as f64 - read * clock.steps as f64).max(0.0)).collect();
    let total: f64 = net.iter().sum();
    std::array::from_fn(|i| if total > 0.0 { net[i] / total } else { 0.0 })
}

/// Runs instances through the f32 engine in parallel (rayon), returning the
/// outcomes in instance order. `progress` gets the count after each block.
pub fn run(instances: &[Instance], tables: &Tables32, progress: &(dyn Fn(usize) + Sync)) -> Vec<Outcome> {
    run_on(Isa::best(), instances, tables, progress)
}

/// [`run`] on the instruction set `isa` (one of [`Isa::supported`]).
pub fn run_on(isa: Isa, instances: &[Instance], tables: &Tables32, progress: &(dyn Fn(usize) + Sync)) -> Vec<Outcome> {
    use rayon::prelude::*;
    assert!(Isa::supported().contains(&isa), "{isa:?} is not supported by this CPU");
    // Each block's end states become outcomes on the worker that ran it.
    let blocks: Vec<(Vec<usize>, Vec<Outcome>)> = super::groups_by_nets(instances, LANES)
        .into_par_iter()
        .map(|(_, members)| {
            // Pad a short block with copies of its last instance; their states are dropped.
            let block: [Instance; LANES] = std::array::from_fn(|l| instances[members[l.min(members.len() - 1)]]);
            let mut evals = Evals::new(tables.evaluate.as_ref(), &block);
            let states = simulate_block_on(isa, &block, tables, &mut evals);
            progress(members.len());
            let outcomes = members
                .iter()
                .zip(&states)
                .zip(evals.into_alarms())
                .map(|((&i, s), alarms)| tables.outcome(&instances[i], s, alarms))
                .collect();
            (members, outcomes)
        })
        .collect();
    super::in_instance_order(blocks, instances.len())
}

/// The instruction sets the engine is compiled for. The arithmetic is
/// identical on every one (no FMA), only the vector width differs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    Avx512,
    Avx2,
    Portable,
}

impl Isa {
    /// Those this CPU runs, widest first (the portable one always).
    pub fn supported() -> Vec<Isa> {
        let mut v = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx512vl")
                && std::is_x86_feature_detected!("avx512dq")
            {
                v.push(Isa::Avx512);
            }
            if std::is_x86_feature_detected!("avx2") {
                v.push(Isa::Avx2);
            }
        }
        v.push(Isa::Portable);
        v
    }

    /// The widest this CPU runs: what [`run`] uses.
    pub fn best() -> Isa {
        Isa::supported()[0]
    }

    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2 => "avx2",
            Isa::Portable => "portable",
        }
    }
}

/// Runs the block with the instructions of `isa`.
fn simulate_block_on(isa: Isa, block: &[Instance; LANES], tables: &Tables32, evals: &mut Evals) -> [State32; LANES] {
    simulate_block_clocked(isa, block, tables, evals, &mut NoClock)
}

/// [`simulate_block_on`], telling `clock` of each stage.
fn simulate_block_clocked<C: StageClock>(
    isa: Isa,
    block: &[Instance; LANES],
    tables: &Tables32,
    evals: &mut Evals,
    clock: &mut C,
) -> [State32; LANES] {
    match isa {
        // SAFETY: `run_on` and `stage_shares` run only a supported `isa`.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { simulate_block_avx512(block, tables, evals, clock) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { simulate_block_avx2(block, tables, evals, clock) },
        _ => simulate_block(block, tables, evals, clock),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2")]
unsafe fn simulate_block_avx512<C: StageClock>(
    block: &[Instance; LANES],
    tables: &Tables32,
    evals: &mut Evals,
    clock: &mut C,
) -> [State32; LANES] {
    simulate_block(block, tables, evals, clock)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn simulate_block_avx2<C: StageClock>(
    block: &[Instance; LANES],
    tables: &Tables32,
    evals: &mut Evals,
    clock: &mut C,
) -> [State32; LANES] {
    simulate_block(block, tables, evals, clock)
}

/// [`run`] with the f32 tables built from `ctx` for this call alone.
pub fn run_batch(instances: &[Instance], ctx: &Context, progress: &(dyn Fn(usize) + Sync)) -> Vec<Outcome> {
    run(instances, &Tables32::new(ctx), progress)
}
