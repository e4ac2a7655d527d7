//! The single-precision layouts shared by the f32 CPU engine
//! ([`crate::batch`]) and the WGSL shader (`shaders/simulate.wgsl`): every
//! per-instance constant rounded to f32 once, here, from the f64
//! [`Instance`], so both backends start from the very same numbers.
//!
//! Only 4-byte scalars and arrays of them, so `#[repr(C)]` and WGSL's
//! storage layout agree without padding rules; `tests/gpu.rs` holds each
//! struct's size and field offsets against the shader's, as naga reports
//! them.

use bytemuck::{Pod, Zeroable};

use crate::Real;
use crate::controller::Law;
use crate::model::GRAVITY;
use crate::sim::{Generator, Instance};

/// "No step" in the u32 step fields (no alarm, no switch, not diverged).
pub const NO_STEP: u32 = u32::MAX;

/// One instance's constants in f32.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct Params32 {
    pub a1: f32,
    pub a2: f32,
    /// M11 = m_a + 2β c2, M12 = m_c + β c2, M22 = m_c, M33 = m33 (payload included).
    pub m_a: f32,
    pub m_c: f32,
    pub beta: f32,
    pub m33: f32,
    /// (m3 + payload) g, and the controller's nominal m3 g.
    pub gravity3: f32,
    pub gravity_nominal: f32,
    pub friction: [f32; 3],
    pub dist_offset: [f32; 3],
    pub dist_amplitude: [f32; 3],
    /// 2π · frequency, rad/s.
    pub dist_omega: [f32; 3],
    pub mbar: [f32; 3],
    pub kd: [f32; 3],
    pub k1: [f32; 3],
    pub k2: [f32; 3],
    /// Infinite limits become f32::MAX: shader compilers may assume finite floats.
    pub torque_limit: [f32; 3],
    pub alpha: f32,
    pub inv_phi: f32,
    pub magnitude: f32,
    pub onset: f32,
    pub h: f32,
    pub lambda: f32,
    pub cusum_drift: f32,
    pub cusum_threshold: f32,
    pub inv_sigma: [f32; 6],
    pub noise_sigma: [f32; 3],
    /// 1 for the sat law, 0 for sign.
    pub sat: u32,
    pub switching: u32,
    pub kind: u32,
    pub joint_mask: u32,
    pub onset_step: u32,
    pub rule: u32,
    pub arm_step: u32,
    pub index: u32,
    pub trajectory: u32,
    /// 1 for the parallel generator.
    pub parallel: u32,
    /// W ≥ 1.
    pub window: u32,
    pub start_at_rest: u32,
}

impl Params32 {
    /// The f32 constants of `i`; sums of f64 parameters are formed in f64
    /// and rounded once.
    pub fn from_instance(i: &Instance) -> Params32 {
        let p = &i.plant;
        let m3 = p.m3 + p.payload;
        let f = |x: Real| x as f32;
        let f3 = |a: [Real; 3]| a.map(f);
        Params32 {
            a1: f(p.a1),
            a2: f(p.a2),
            m_a: f(p.i1
                + p.i2
                + p.i3
                + p.m1 * p.lc1 * p.lc1
                + p.m2 * (p.a1 * p.a1 + p.lc2 * p.lc2)
                + m3 * (p.a1 * p.a1 + p.a2 * p.a2)),
            m_c: f(p.i2 + p.i3 + p.m2 * p.lc2 * p.lc2 + m3 * p.a2 * p.a2),
            beta: f(p.a1 * (p.m2 * p.lc2 + m3 * p.a2)),
            m33: f(m3),
            gravity3: f(m3 * GRAVITY),
            gravity_nominal: f(i.gains.m3_nominal * GRAVITY),
            friction: f3(p.friction),
            dist_offset: f3(p.dist_offset),
            dist_amplitude: f3(p.dist_amplitude),
            dist_omega: p.dist_freq.map(|hz| f(std::f64::consts::TAU * hz)),
            mbar: f3(i.gains.mbar),
            kd: f3(i.gains.kd),
            k1: f3(i.gains.k1),
            k2: f3(i.gains.k2),
            torque_limit: i.gains.torque_limit.map(|l| (l as f32).min(f32::MAX)),
            alpha: f(i.gains.alpha),
            inv_phi: f(1.0 / i.gains.phi),
            magnitude: f(i.fault.magnitude),
            onset: f(i.fault.onset),
            h: i.detector.h as f32,
            lambda: f(i.detector.lambda),
            cusum_drift: f(i.detector.cusum_drift),
            cusum_threshold: f(i.detector.cusum_threshold),
            inv_sigma: i.detector.sigma_r.map(|s| f(1.0 / s)),
            noise_sigma: f3(i.noise_sigma),
            sat: (Law::from_u32(i.gains.law) == Law::Sat) as u32,
            switching: i.gains.switching,
            kind: i.fault.kind,
            joint_mask: i.fault.joint_mask,
            onset_step: i.fault.onset_step,
            rule: i.detector.rule,
            arm_step: i.detector.arm_step,
            index: i.index,
            trajectory: i.trajectory,
            parallel: (i.generator == Generator::Parallel as u32) as u32,
            window: i.window.max(1),
            start_at_rest: (i.start_at_rest != 0) as u32,
        }
    }

    /// Whether d(t) can be nonzero: only then is it evaluated.
    pub fn disturbed(&self) -> bool {
        self.dist_amplitude.iter().chain(&self.dist_offset).any(|&x| x != 0.0)
    }
}

/// One instance's evolving state and outcome accumulators, as the shader
/// keeps it between dispatches. Positions and velocities are deviations
/// from the reference (δq = q − q_ref), see docs/MODEL.md.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct State32 {
    pub dq: [f32; 3],
    pub dqd: [f32; 3],
    pub tau_prev: [f32; 3],
    /// δq_m at k − 1 and k − 2, each relative to its own step's reference.
    pub dqm_prev: [f32; 3],
    pub dqm_prev2: [f32; 3],
    /// A stuck sensor's frozen δq_m, relative to the reference at `frozen_step`.
    pub frozen: [f32; 3],
    /// The prediction for this step, relative to this step's reference.
    pub dpred: [f32; 6],
    pub counts: [f32; 6],
    pub cusum: [f32; 6],
    pub pre_sq: [f32; 4],
    pub post_sq: [f32; 4],
    pub post_max: [f32; 4],
    pub meas_sq: [f32; 4],
    pub tau_sq: [f32; 3],
    pub tau_peak: [f32; 3],
    pub tau_tv: [f32; 3],
    pub pre_n: f32,
    pub post_n: f32,
    pub exposure: f32,
    pub frozen_step: u32,
    pub switched: u32,
    pub alarm_step: u32,
    pub alarm_joint: u32,
    pub switch_step: u32,
    pub diverged_step: u32,
    pub alive: u32,
    pub _pad: u32,
}

/// One control step of one path, as the shader reads it (see
/// [`crate::batch::Track32`] for what each field holds).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct StepRow32 {
    pub q_hi: [f32; 3],
    pub q_lo: [f32; 3],
    pub qd: [f32; 3],
    pub qdd: [f32; 3],
    pub vel_corr: [f32; 3],
    pub acc_corr: [f32; 3],
    pub inc: [f32; 6],
}

/// Study-wide values of one dispatch (a uniform buffer).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct Globals32 {
    pub seed_lo: u32,
    pub seed_hi: u32,
    pub ts: f32,
    pub steps: u32,
    pub substeps: u32,
    /// Rows of the stage table per path: steps · 2 · substeps + 1.
    pub fine_rows: u32,
    /// Instances in this batch.
    pub count: u32,
    /// The control steps this dispatch advances: [step_begin, step_end).
    pub step_begin: u32,
    pub step_end: u32,
    // Uniform buffers round structs to 16 bytes (and disallow u32 arrays).
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}
