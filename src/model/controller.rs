//! The switched time-delay controller (docs/MODEL.md §5, the paper's eqs. 16–18).

use serde::{Deserialize, Serialize};

use crate::Real;
use crate::model::plant::{GRAVITY, Vec3};
use crate::model::stages::control;

/// The discontinuous term of the sliding law.
/// The discriminants of [`Law`] and [`SwitchRule`] are the shader's tags
/// (held by a test).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    /// K sign(s), sign(0) = +1 (the paper's).
    Sign = 0,
    /// K sat(s / φ), a boundary layer of width φ.
    Sat = 1,
}

/// What switches the gain from K1 to K2 (the switch latches).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwitchRule {
    /// The detector's first alarm (default).
    Detector = 0,
    /// The paper's |e_i| > α on any joint, on the measured error.
    Tracking = 1,
    /// Whichever of the two comes first.
    Either = 2,
    /// Never switch (the paper's Cases 1 and 2).
    Never = 3,
    /// An ideal detector: K2 from the first step at or after t_f + d
    /// ([`Gains::oracle_step`]); never in a fault-free run.
    Oracle = 4,
}

/// One gain set. All per-joint arrays are diagonals.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gains {
    /// M̄, the constant inertia estimate.
    pub mbar: [Real; 3],
    /// K_d, 1/s.
    pub kd: [Real; 3],
    /// K1, the low sliding gain (before the switch).
    pub k1: [Real; 3],
    /// K2, the high sliding gain (after the switch).
    pub k2: [Real; 3],
    /// Torque limits |τ_i| ≤ limit_i; infinity for none.
    pub torque_limit: [Real; 3],
    /// α of the tracking switch rule, rad or m.
    pub alpha: Real,
    /// φ of the sat law.
    pub phi: Real,
    /// Nominal m3 for the start-up gravity hold, kg: the study's arm's m3,
    /// without the payload the controller does not know of.
    pub m3_nominal: Real,
    /// Nominal g for the same hold, m/s²: the study's arm's.
    pub g_nominal: Real,
    pub law: Law,
    pub switching: SwitchRule,
    /// The step the `oracle` rule switches at: the first k with
    /// k t_s ≥ t_f + d (None in a fault-free run), computed once in f64.
    pub oracle_step: Option<u32>,
}

impl Default for Gains {
    /// The paper's gains for Cases 1–3.
    fn default() -> Self {
        Gains {
            mbar: [0.03; 3],
            kd: [1.9; 3],
            k1: [1.5; 3],
            k2: [6.1; 3],
            torque_limit: [Real::INFINITY; 3],
            alpha: 0.2,
            phi: 0.05,
            m3_nominal: 0.1,
            g_nominal: GRAVITY,
            law: Law::Sign,
            switching: SwitchRule::Detector,
            oracle_step: None,
        }
    }
}

/// The controller's memory between steps.
#[derive(Clone, Debug)]
pub struct Tdc {
    pub gains: Gains,
    pub ts: Real,
    /// τ_{k−1} after clamping.
    tau_prev: Vec3,
    /// q_m,k−1 and q_m,k−2.
    qm_prev: [Vec3; 2],
    /// Steps seen so far.
    k: u32,
    /// The latched switch: K2 from now on.
    pub switched: bool,
}

/// What one step of the controller produced.
#[derive(Clone, Copy, Debug)]
pub struct ControlOutput {
    pub tau: Vec3,
    pub s: Vec3,
}

impl Tdc {
    pub fn new(gains: Gains, ts: Real) -> Self {
        Tdc { gains, ts, tau_prev: Vec3::zeros(), qm_prev: [Vec3::zeros(); 2], k: 0, switched: false }
    }

    /// τ_k from the measurement and reference at step k. `switch_now` latches
    /// the switch before τ_k is computed (an alarm at k switches τ_k itself).
    pub fn step(
        &mut self,
        qm: &Vec3,
        qdm: &Vec3,
        q_ref: &Vec3,
        qd_ref: &Vec3,
        qdd_ref: &Vec3,
        switch_now: bool,
    ) -> ControlOutput {
        let g = &self.gains;
        if switch_now {
            self.switched = true;
        }
        let gain = if self.switched { g.k2 } else { g.k1 };
        // No delayed sample before k = 2: hold gravity with the nominal payload.
        let hold = [0.0, 0.0, g.m3_nominal * g.g_nominal];
        let (mut tau, mut s) = (Vec3::zeros(), Vec3::zeros());
        for j in 0..3 {
            let (e, ed) = (q_ref[j] - qm[j], qd_ref[j] - qdm[j]);
            s[j] = control::sliding(e, ed, g.kd[j]);
            let switching = match g.law {
                Law::Sign => control::sign(s[j]),
                Law::Sat => control::sat(s[j] / g.phi),
            };
            let desired = control::desired(qdd_ref[j], g.kd[j], ed, gain[j], switching);
            let base = match self.k < 2 {
                true => hold[j],
                false => {
                    let [q1, q2] = [self.qm_prev[0][j], self.qm_prev[1][j]];
                    let qdd_est = control::second_difference(qm[j], q1, q2, self.ts * self.ts);
                    control::delayed(self.tau_prev[j], g.mbar[j], qdd_est)
                }
            };
            tau[j] = control::torque(base, g.mbar[j], desired, g.torque_limit[j]);
        }
        self.tau_prev = tau;
        self.qm_prev = [*qm, self.qm_prev[0]];
        self.k += 1;
        ControlOutput { tau, s }
    }
}

/// The largest scale c for which M̄ = c · diag(`mbar`) keeps the
/// time-delay estimate's error map contracting at every q of `qs`:
/// ‖I − M(q)⁻¹ M̄‖₂ < 1 for 0 < c < the value returned (docs/MODEL.md §5).
/// M(q) is block-diagonal (joints 1–2, joint 3), so the norm is the larger
/// of the 2×2 block's (closed form, stable near I) and |1 − c m̄₃/m₃₃|; the set of such c
/// is an interval from 0 (the norm is convex in c and 1 at c = 0), found
/// by bisection per q. None where no c > 0 contracts at some q.
pub fn stable_mbar_scale(
    arm: &crate::model::plant::PlantParams,
    mbar: [Real; 3],
    qs: impl Iterator<Item = Vec3>,
) -> Option<Real> {
    let mut limit = 2.0 * arm.m3_total() / mbar[2];
    for q in qs {
        let m = arm.mass_matrix(&q);
        let det = m.m11 * m.m22 - m.m12 * m.m12;
        // A = M⁻¹ diag(m̄₁, m̄₂) on the 2×2 block.
        let a = [[m.m22 * mbar[0] / det, -m.m12 * mbar[1] / det], [-m.m12 * mbar[0] / det, m.m11 * mbar[1] / det]];
        // σ_max of B = [[p, q], [r, s]] is (√((p + s)² + (q − r)²) + √((p − s)² + (q + r)²)) / 2,
        // free of the cancellation of the textbook form near B = I.
        let norm = |c: Real| {
            let (p, q, r, s) = (1.0 - c * a[0][0], -c * a[0][1], -c * a[1][0], 1.0 - c * a[1][1]);
            0.5 * ((p + s).hypot(q - r) + (p - s).hypot(q + r))
        };
        let scale = 1.0 / (a[0][0].abs() + a[1][1].abs() + a[0][1].abs() + a[1][0].abs());
        let mut lo = 1e-6 * scale;
        if norm(lo) >= 1.0 {
            return None;
        }
        let mut hi = lo;
        while norm(hi) < 1.0 {
            hi *= 2.0;
            if hi > 1e12 * scale {
                break;
            }
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if norm(mid) < 1.0 { lo = mid } else { hi = mid }
        }
        limit = limit.min(lo);
    }
    Some(limit)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::plant::PlantParams;

    /// With one M̄ on joints 1 and 2, M⁻¹M̄ is symmetric: the norm is
    /// max |1 − c m̄/λᵢ(M)| and the limit is 2 λ_min(M)/m̄ over the path
    /// (and 2 m₃₃/m̄₃ for joint 3), from nalgebra's eigenvalues.
    #[test]
    fn the_stable_range_of_a_uniform_mbar_is_twice_the_smallest_inertia_eigenvalue() {
        let arm = PlantParams::default();
        let qs: Vec<Vec3> = (0..50).map(|i| Vec3::new(0.1, -1.5 + 0.06 * i as Real, 0.2)).collect();
        for (m12, m3) in [(0.03, 0.03), (0.2, 0.5), (1.0, 1.0)] {
            let got = stable_mbar_scale(&arm, [m12, m12, m3], qs.iter().copied()).unwrap();
            let block = qs
                .iter()
                .map(|q| {
                    let m = arm.mass_matrix(q);
                    let e = nalgebra::Matrix2::new(m.m11, m.m12, m.m12, m.m22).symmetric_eigen();
                    2.0 * e.eigenvalues.min() / m12
                })
                .fold(Real::INFINITY, Real::min);
            let want = block.min(2.0 * arm.mass_matrix(&qs[0]).m33 / m3);
            assert!((got - want).abs() <= 1e-9 * want, "{m12}, {m3}: {got} against {want}");
        }
        // The paper's M̄ = 0.03 is well inside on the paper's arm.
        assert!(stable_mbar_scale(&arm, [0.03; 3], qs.iter().copied()).unwrap() > 1.0);
    }
}
