//! Sensor and actuator faults and the measurement they corrupt (docs/MODEL.md §2, §4).

use serde::{Deserialize, Serialize};

use crate::Real;
use crate::model::plant::Vec3;
use crate::model::rng;

/// What goes wrong, from the onset step on. The discriminants are the
/// shader's tags (`FAULT_*` in shaders/stages/layout.wgsl, held by a test).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// No fault: a false-alarm run.
    None = 0,
    /// Δq = b.
    Bias = 1,
    /// Δq = ρ (t_k − t_f).
    Drift = 2,
    /// The measurement freezes at its value of step k_f − 1.
    Stuck = 3,
    /// Extra white noise of σ_f on the measurement.
    Noise = 4,
    /// The joint delivers (1 − γ) of the commanded torque.
    LossOfEffectiveness = 5,
}

impl FaultKind {
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::None => "none",
            FaultKind::Bias => "bias",
            FaultKind::Drift => "drift",
            FaultKind::Stuck => "stuck",
            FaultKind::Noise => "noise",
            FaultKind::LossOfEffectiveness => "loss_of_effectiveness",
        }
    }
}

/// One instance's fault, resolved to numbers (random draws already made).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaultParams {
    pub kind: FaultKind,
    /// Bit j set: joint j + 1 is faulty.
    pub joint_mask: u32,
    /// k_f, the first control step with t_k ≥ t_f (computed once, in f64).
    pub onset_step: u32,
    /// b (rad or m), ρ (rad/s or m/s), σ_f (rad or m) or γ (1), by kind.
    pub magnitude: Real,
    /// t_f, s. For a fault-free run, the onset that splits its pre/post windows.
    pub onset: Real,
}

impl FaultParams {
    /// No fault; `onset` (and its step) only splits the run's error windows.
    pub fn none(onset: Real, onset_step: u32) -> FaultParams {
        FaultParams { kind: FaultKind::None, joint_mask: 0, onset_step, magnitude: 0.0, onset }
    }

    pub fn hits(&self, joint: usize) -> bool {
        self.kind != FaultKind::None && self.joint_mask & (1 << joint) != 0
    }

    pub fn active(&self, k: u32) -> bool {
        self.kind != FaultKind::None && k >= self.onset_step
    }

    /// The torque the joints deliver for a commanded τ.
    pub fn applied_torque(&self, tau: &Vec3, k: u32) -> Vec3 {
        let mut out = *tau;
        if self.kind == FaultKind::LossOfEffectiveness && self.active(k) {
            for j in 0..3 {
                if self.hits(j) {
                    out[j] *= 1.0 - self.magnitude;
                }
            }
        }
        out
    }
}

/// The first step k with k t_s ≥ t (the rule of docs/MODEL.md §4, evaluated in f64).
pub fn first_step_at(t: Real, ts: Real) -> u32 {
    if t <= 0.0 {
        return 0;
    }
    let mut k = (t / ts).floor().max(0.0) as u32;
    while k > 0 && (k - 1) as Real * ts >= t {
        k -= 1;
    }
    // Saturates at u32::MAX (no step reaches it) rather than wrapping.
    while k < u32::MAX && (k as Real * ts) < t {
        k += 1;
    }
    k
}

/// The measurement chain of one instance: noise, sensor fault, and the
/// backward-difference velocity.
#[derive(Clone, Debug)]
pub struct Sensor {
    pub seed: u64,
    /// The random-number key ([`crate::model::instance::Instance::rng_key`]).
    pub key: u32,
    /// σ per joint, rad or m.
    pub noise_sigma: [Real; 3],
    /// The encoder's count r per joint (0: a continuous reading).
    pub resolution: [Real; 3],
    pub fault: FaultParams,
    pub ts: Real,
    /// q_m at k − 1, for the velocity and for a stuck fault.
    prev: Option<Vec3>,
    /// The frozen value of a stuck sensor.
    frozen: Option<Vec3>,
}

impl Sensor {
    pub fn new(
        seed: u64,
        key: u32,
        noise_sigma: [Real; 3],
        resolution: [Real; 3],
        fault: FaultParams,
        ts: Real,
    ) -> Self {
        Sensor { seed, key, noise_sigma, resolution, fault, ts, prev: None, frozen: None }
    }

    /// q_m,k = q_k + n_k + Δq_k, read by the encoder as r · floor(q_m / r + ½)
    /// where r > 0, and q̇_m,k; at k = 0 the velocity is the true one.
    pub fn measure(&mut self, k: u32, q: &Vec3, qd_true: &Vec3) -> (Vec3, Vec3) {
        let f = self.fault;
        let t = k as Real * self.ts;
        let mut qm = Vec3::zeros();
        for j in 0..3 {
            let mut v = q[j];
            if self.noise_sigma[j] > 0.0 {
                v += self.noise_sigma[j] * rng::normal(self.seed, self.key, k, rng::MEAS_NOISE + j as u32);
            }
            if f.hits(j) && f.active(k) {
                match f.kind {
                    FaultKind::Bias => v += f.magnitude,
                    FaultKind::Drift => v += f.magnitude * (t - f.onset),
                    FaultKind::Noise => {
                        v += f.magnitude * rng::normal(self.seed, self.key, k, rng::FAULT_NOISE + j as u32)
                    }
                    FaultKind::None | FaultKind::Stuck | FaultKind::LossOfEffectiveness => {}
                }
            }
            let r = self.resolution[j];
            qm[j] = if r > 0.0 { r * (v / r + 0.5).floor() } else { v };
        }
        if f.kind == FaultKind::Stuck && f.active(k) {
            // Frozen at q_m,k_f−1; with k_f = 0 at the fault-free q_m,0.
            let frozen = *self.frozen.get_or_insert(self.prev.unwrap_or(qm));
            for j in (0..3).filter(|&j| f.hits(j)) {
                qm[j] = frozen[j];
            }
        }
        let qdm = match self.prev {
            Some(p) => (qm - p) / self.ts,
            None => *qd_true,
        };
        self.prev = Some(qm);
        (qm, qdm)
    }
}
