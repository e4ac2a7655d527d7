//! Stage 5, control (docs/MODEL.md §5): the switched TDC's law, one joint
//! at a time. The f64 reference (`Tdc::step`) and the f32 lanes call these;
//! each engine forms its own inputs (the lanes from the deviation
//! δq = q − q_ref, with e = −δq_m, and their boundary layer as s · (1/φ)
//! where the reference divides by φ). The WGSL twin is `control` in
//! shaders/stages/control.wgsl.

use super::{Float, Mask, Scalar, one, zero};

/// The sliding variable s = ė + K_d e.
#[inline(always)]
pub fn sliding<F: Float>(e: F, ed: F, kd: F) -> F {
    ed + kd * e
}

/// sign(s): 1 where s ≥ 0, −1 elsewhere (a NaN s included).
#[inline(always)]
pub fn sign<F: Float>(s: F) -> F {
    s.ge(zero()).select(one(), -one::<F>())
}

/// sat(x) = x clamped to [−1, 1], for x = s/φ as the engine forms it.
#[inline(always)]
pub fn sat<F: Float>(x: F) -> F {
    x.clamp(-one::<F>(), one())
}

/// q̈ estimated from the last three measured positions:
/// (q_k − 2 q_{k−1} + q_{k−2}) / ts2, ts2 = T_s².
#[inline(always)]
pub fn second_difference<F: Float>(q: F, q1: F, q2: F, ts2: F::Scalar) -> F {
    (q - q1.scale(F::Scalar::of(2.0)) + q2) / F::splat(ts2)
}

/// The time-delay estimate of what the torque holds beyond M̄ q̈:
/// τ_{k−1} − M̄ q̈_est.
#[inline(always)]
pub fn delayed<F: Float>(tau_prev: F, mbar: F, qdd_est: F) -> F {
    tau_prev - mbar * qdd_est
}

/// The acceleration the law asks for: q̈_ref + K_d ė + K · sw, with K the
/// gain in force (K1, or K2 once switched) and sw the switching term.
#[inline(always)]
pub fn desired<F: Float>(qdd_ref: F, kd: F, ed: F, gain: F, sw: F) -> F {
    qdd_ref + kd * ed + gain * sw
}

/// τ = base + M̄ · desired, clamped to ±lim.
#[inline(always)]
pub fn torque<F: Float>(base: F, mbar: F, desired: F, lim: F) -> F {
    (base + mbar * desired).clamp(-lim, lim)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_law_follows_its_definitions() {
        assert_eq!(sliding(0.5, -1.0, 4.0), 1.0);
        assert_eq!((sign(0.0), sign(-1e-300), sign(f64::NAN)), (1.0, -1.0, -1.0));
        assert_eq!((sat(0.25f64), sat(3.0f64), sat(-3.0f64)), (0.25, 1.0, -1.0));
        // q = t² sampled at t = 0, 1, 2 (T_s = 1): q̈ = 2.
        assert_eq!(second_difference(4.0, 1.0, 0.0, 1.0), 2.0);
        assert_eq!(delayed(10.0, 2.0, 3.0), 4.0);
        assert_eq!(desired(1.0, 2.0, 3.0, 4.0, -1.0), 3.0);
        assert_eq!(
            (torque(1.0, 2.0, 3.0, 100.0), torque(1.0, 2.0, 3.0, 5.0), torque(1.0, 2.0, -3.0, 5.0)),
            (7.0, 5.0, -5.0)
        );
    }
}
