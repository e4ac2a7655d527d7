//! The single-precision layouts shared by the f32 lanes engine
//! ([`super::lanes`]) and the WGSL shader (`shaders/stages/`): every
//! per-instance constant rounded to f32 once, here, from the f64
//! [`Instance`], so both engines start from the very same numbers. This is
//! also the one place where the model's enums become the shader's integer
//! tags.
//!
//! Only 4-byte scalars and arrays of them, so `#[repr(C)]` and WGSL's
//! storage layout agree without padding rules; a test holds each struct's
//! size and field offsets against the shader's, as naga reports them.
//!
//! [`Params`] and [`State`] are generic over the float and word types: with
//! `f32`/`u32` they are one instance as the shader reads it, with lane
//! vectors they are a block of the lanes engine, and [`to_lanes`] /
//! [`from_lanes`] move between the two without naming a field.

use bytemuck::{Pod, Zeroable};

use super::simd::{LANES, V};
use crate::Real;
use crate::model::controller::Law;
use crate::model::instance::{Generator, Instance};

/// "No step" in the u32 step fields (no alarm, no switch, not diverged).
pub const NO_STEP: u32 = u32::MAX;

/// One instance's constants: [`Params32`] for one instance, lane vectors
/// for a block of the lanes engine.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params<F, U> {
    pub a1: F,
    pub a2: F,
    /// M11 = m_a + 2β c2, M12 = m_c + β c2, M22 = m_c, M33 = m33 (payload included).
    pub m_a: F,
    pub m_c: F,
    pub beta: F,
    pub m33: F,
    /// (m3 + payload) g, and the controller's nominal m3 g.
    pub gravity3: F,
    pub gravity_nominal: F,
    pub friction: [F; 3],
    pub dist_offset: [F; 3],
    pub dist_amplitude: [F; 3],
    /// 2π · frequency, rad/s.
    pub dist_omega: [F; 3],
    pub mbar: [F; 3],
    pub kd: [F; 3],
    pub k1: [F; 3],
    pub k2: [F; 3],
    /// Infinite limits become f32::MAX: shader compilers may assume finite floats.
    pub torque_limit: [F; 3],
    pub alpha: F,
    pub inv_phi: F,
    pub magnitude: F,
    pub onset: F,
    pub h: F,
    pub lambda: F,
    pub cusum_drift: F,
    pub cusum_threshold: F,
    pub inv_sigma: [F; 6],
    pub noise_sigma: [F; 3],
    /// The encoder's count r per joint and f32(1/r) (both 0 where r = 0).
    pub resolution: [F; 3],
    pub inv_resolution: [F; 3],
    /// 1 for the sat law, 0 for sign.
    pub sat: U,
    pub switching: U,
    pub kind: U,
    pub joint_mask: U,
    pub onset_step: U,
    pub rule: U,
    pub arm_step: U,
    /// The random-number key (docs/MODEL.md §9).
    pub rng_key: U,
    pub trajectory: U,
    /// 1 for the parallel generator.
    pub parallel: U,
    /// W ≥ 1.
    pub window: U,
    pub start_at_rest: U,
    /// The `oracle` rule's switching step (NO_STEP in a fault-free run).
    pub oracle_step: U,
    /// 1 for the `iid` null model (z drawn, not computed).
    pub iid: U,
}

/// One instance's constants in f32, as the shader reads them.
pub type Params32 = Params<f32, u32>;
/// One instance's state in f32, as the shader keeps it.
pub type State32 = State<f32, u32>;
/// A block of [`LANES`] instances' constants and state: [`Params32`] and
/// [`State32`] of each lane, transposed.
pub type LaneParams = Params<V, [u32; LANES]>;
pub type LaneState = State<V, [u32; LANES]>;

// SAFETY: every field is a 4-byte scalar (or an array of them) of a Pod type,
// so these structs have no padding (asserted below) and any bits are valid.
macro_rules! pod {
    ($($t:ty),*) => {$(
        unsafe impl Zeroable for $t {}
        unsafe impl Pod for $t {}
    )*};
}
pod!(Params32, State32, LaneParams, LaneState);
const _: () = assert!(std::mem::size_of::<LaneParams>() == LANES * std::mem::size_of::<Params32>());
const _: () = assert!(std::mem::size_of::<LaneState>() == LANES * std::mem::size_of::<State32>());
const _: () =
    assert!(std::mem::size_of::<Params32>().is_multiple_of(4) && std::mem::size_of::<State32>().is_multiple_of(4));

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
            gravity3: f(m3 * p.gravity),
            gravity_nominal: f(i.gains.m3_nominal * i.gains.g_nominal),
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
            resolution: f3(i.resolution),
            inv_resolution: i.resolution.map(|r| if r > 0.0 { f(1.0 / r) } else { 0.0 }),
            sat: (i.gains.law == Law::Sat) as u32,
            switching: i.gains.switching as u32,
            kind: i.fault.kind as u32,
            joint_mask: i.fault.joint_mask,
            onset_step: i.fault.onset_step,
            rule: i.detector.rule as u32,
            arm_step: i.detector.arm_step,
            rng_key: i.rng_key,
            trajectory: i.trajectory,
            parallel: (i.generator == Generator::Parallel) as u32,
            window: i.window.max(1),
            start_at_rest: i.start_at_rest as u32,
            oracle_step: i.gains.oracle_step.unwrap_or(NO_STEP),
            iid: (i.generator == Generator::Iid) as u32,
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
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State<F, U> {
    pub dq: [F; 3],
    pub dqd: [F; 3],
    pub tau_prev: [F; 3],
    /// δq_m at k − 1 and k − 2, each relative to its own step's reference.
    pub dqm_prev: [F; 3],
    pub dqm_prev2: [F; 3],
    /// A stuck sensor's frozen δq_m, relative to the reference at `frozen_step`.
    pub frozen: [F; 3],
    /// The prediction for this step, relative to this step's reference.
    pub dpred: [F; 6],
    pub counts: [F; 6],
    pub cusum: [F; 6],
    pub pre_sq: [F; 4],
    pub post_sq: [F; 4],
    pub post_max: [F; 4],
    pub meas_sq: [F; 4],
    pub tau_sq: [F; 3],
    pub tau_peak: [F; 3],
    pub tau_tv: [F; 3],
    pub pre_n: F,
    pub post_n: F,
    pub exposure: F,
    /// Residual consistency over the armed fault-free steps: Σz, Σz²,
    /// Σ z_k z_(k−1) per channel, the last z and the number of steps.
    pub z_sum: [F; 6],
    pub z_sq: [F; 6],
    pub z_lag: [F; 6],
    pub z_prev: [F; 6],
    pub z_n: F,
    pub frozen_step: U,
    pub switched: U,
    pub alarm_step: U,
    pub alarm_joint: U,
    pub switch_step: U,
    pub diverged_step: U,
    pub alive: U,
    pub _pad: U,
}

impl State32 {
    /// The state at k = 0: on the reference (δq = 0), or at rest on it
    /// (δq̇ = −q̇_ref,0); no alarm, no switch, alive. The shader starts from
    /// the same numbers.
    pub fn initial(p: &Params32, qd_ref0: [f32; 3]) -> State32 {
        State32 {
            dqd: if p.start_at_rest != 0 { qd_ref0.map(|x| -x) } else { [0.0; 3] },
            frozen_step: NO_STEP,
            alarm_step: NO_STEP,
            switch_step: NO_STEP,
            diverged_step: NO_STEP,
            alive: 1,
            ..State32::zeroed()
        }
    }
}

/// One control step of one path, as the shader reads it.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct StepRow32 {
    /// q_ref,k split as hi + lo (both f32), so differences stay exact.
    pub q_hi: [f32; 3],
    pub q_lo: [f32; 3],
    pub qd: [f32; 3],
    pub qdd: [f32; 3],
    /// q̇_ref,k − (q_ref,k − q_ref,k−1) / t_s (0 at k = 0).
    pub vel_corr: [f32; 3],
    /// (q_ref,k − 2 q_ref,k−1 + q_ref,k−2) / t_s² (0 for k < 2).
    pub acc_corr: [f32; 3],
    /// (q, q̇)_ref,k+1 − (q, q̇)_ref,k (0 at the last step).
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
    /// One-pass evaluation: words per instance of the evaluation buffer (0:
    /// none), the lengths of the h, λ and H lists, and the longest h.
    pub eval_stride: u32,
    pub eval_h: u32,
    pub eval_lambda: u32,
    pub eval_cusum: u32,
    pub eval_h_max: u32,
    // Uniform buffers round structs to 16 bytes (and disallow u32 arrays).
    pub _pad0: u32,
    pub _pad1: u32,
}

/// Where one instance's counts go in the device's tally
/// (shaders/stages/tally.wgsl, laid out by [`super::gpu_tally`]).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct TallyKey32 {
    /// The first word of its cell's bins.
    pub bins: u32,
    /// [`crate::model::instance::deadline_end`]: an alarm at k is within
    /// the deadline when k_f ≤ k < this.
    pub deadline_end: u32,
}

/// Reinterprets `LANES` structs of 4-byte words as one struct of lane
/// vectors with the same fields in the same order (word f of lane l goes to
/// word f·LANES + l), and back. This is how the lanes engine gathers its
/// per-lane [`Params`] and [`State`] from the very structs the shader reads,
/// with no field copied by hand.
pub fn to_lanes<S: Pod, L: Pod>(items: &[S; LANES]) -> L {
    let w = std::mem::size_of::<S>() / 4;
    assert_eq!(std::mem::size_of::<L>(), w * LANES * 4, "a lane struct holds LANES copies of each word");
    let mut words = vec![0u32; w * LANES];
    for (l, item) in items.iter().enumerate() {
        for (f, &x) in bytemuck::cast_slice::<S, u32>(std::slice::from_ref(item)).iter().enumerate() {
            words[f * LANES + l] = x;
        }
    }
    bytemuck::pod_read_unaligned(bytemuck::cast_slice(&words))
}

/// The inverse of [`to_lanes`].
pub fn from_lanes<S: Pod, L: Pod>(lanes: &L) -> [S; LANES] {
    let w = std::mem::size_of::<S>() / 4;
    assert_eq!(std::mem::size_of::<L>(), w * LANES * 4, "a lane struct holds LANES copies of each word");
    let words: &[u32] = bytemuck::cast_slice(std::slice::from_ref(lanes));
    std::array::from_fn(|l| {
        let mine: Vec<u32> = (0..w).map(|f| words[f * LANES + l]).collect();
        bytemuck::pod_read_unaligned(bytemuck::cast_slice(&mine))
    })
}
