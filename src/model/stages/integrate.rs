//! Stage 7, integrate (docs/MODEL.md §1.3): classical RK4 with the torque
//! held, and what of the equation of motion does not depend on how an
//! engine forms M(q): the Coriolis forces and the closed-form solve of the
//! mass matrix's block form. The f64
//! plant and the f32 lanes (in the deviation form, through their own
//! acceleration, [`Dynamics`]) call these; the WGSL twins are in
//! `integrate` (shaders/stages/integrate.wgsl) and in `accel`
//! (shaders/stages/plant.wgsl), each
//! under a comment naming its kernel.

use super::{Float, Scalar};

/// a + b · c per joint.
#[inline(always)]
pub fn axpy<F: Float>(a: &[F; 3], b: &[F; 3], c: F::Scalar) -> [F; 3] {
    [a[0] + b[0].scale(c), a[1] + b[1].scale(c), a[2] + b[2].scale(c)]
}

/// q̈ of an arm, as one engine computes it, at a point of an RK4 step.
/// A named type with an always-inlined method rather than a closure: the
/// f32 engine's stages are compiled per instruction set, and a closure
/// LLVM declines to inline is compiled without it (half the speed).
pub trait Dynamics<F: Float> {
    /// q̈ at `node` (0 at the step's start, 1 at its midpoint, 2 at its
    /// end: an engine with tables per node reads them by it) and time t.
    fn accel(&self, node: usize, t: F::Scalar, q: &[F; 3], qd: &[F; 3]) -> [F; 3];
}

/// One RK4 step of (q, q̇) from t0 over h.
#[inline(always)]
pub fn rk4<F: Float>(q: [F; 3], qd: [F; 3], t0: F::Scalar, h: F::Scalar, arm: &impl Dynamics<F>) -> ([F; 3], [F; 3]) {
    let half = F::Scalar::of(0.5) * h;
    let a1 = arm.accel(0, t0, &q, &qd);
    let (q2, qd2) = (axpy(&q, &qd, half), axpy(&qd, &a1, half));
    let a2 = arm.accel(1, t0 + half, &q2, &qd2);
    let (q3, qd3) = (axpy(&q, &qd2, half), axpy(&qd, &a2, half));
    let a3 = arm.accel(1, t0 + half, &q3, &qd3);
    let (q4, qd4) = (axpy(&q, &qd3, h), axpy(&qd, &a3, h));
    let a4 = arm.accel(2, t0 + h, &q4, &qd4);
    (weighted(&q, [&qd, &qd2, &qd3, &qd4], h), weighted(&qd, [&a1, &a2, &a3, &a4], h))
}

/// x + (d1 + 2 d2 + 2 d3 + d4) · h/6, per joint.
#[inline(always)]
fn weighted<F: Float>(x: &[F; 3], d: [&[F; 3]; 4], h: F::Scalar) -> [F; 3] {
    let (two, sixth) = (F::Scalar::of(2.0), h / F::Scalar::of(6.0));
    let mut out = *x;
    for j in 0..3 {
        out[j] = x[j] + (d[0][j] + d[1][j].scale(two) + d[2][j].scale(two) + d[3][j]).scale(sixth);
    }
    out
}

/// c(q, q̇) = C(q, q̇) q̇ from bs2 = β sin q2 (β = a1 (m2 lc2 + m3 a2)):
/// (−bs2 (2 q̇1 q̇2 + q̇2²), bs2 q̇1², 0).
#[inline(always)]
pub fn coriolis<F: Float>(bs2: F, qd: &[F; 3]) -> [F; 3] {
    let two = F::Scalar::of(2.0);
    [-bs2 * ((qd[0] * qd[1]).scale(two) + qd[1] * qd[1]), bs2 * qd[0] * qd[0], super::zero()]
}

/// M⁻¹ r for M = [[m11, m12, 0], [m12, m22, 0], [0, 0, m33]], the 2×2
/// block inverted in closed form.
#[inline(always)]
pub fn solve_mass<F: Float>(m11: F, m12: F, m22: F, m33: F, r: &[F; 3]) -> [F; 3] {
    let det = m11 * m22 - m12 * m12;
    [(m22 * r[0] - m12 * r[1]) / det, (m11 * r[1] - m12 * r[0]) / det, r[2] / m33]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// q̈ = −q.
    struct Spring;
    impl Dynamics<f64> for Spring {
        fn accel(&self, _: usize, _: f64, q: &[f64; 3], _: &[f64; 3]) -> [f64; 3] {
            q.map(|x| -x)
        }
    }

    /// On q̈ = −q (ω = 1) one step's error against the closed form cos t,
    /// −sin t is O(h⁵), and the solve inverts the mass matrix it is given.
    #[test]
    fn rk4_is_fourth_order_and_the_solve_inverts() {
        let err = |h: f64| {
            let (q, qd) = rk4([1.0; 3], [0.0; 3], 0.0, h, &Spring);
            (q[0] - h.cos()).abs().max((qd[0] + h.sin()).abs())
        };
        let (e1, e2) = (err(0.1), err(0.05));
        assert!(e1 < 1e-6 && (e1 / e2 - 32.0).abs() < 2.0, "{e1:e} {e2:e}: ratio {}", e1 / e2);
        let (m11, m12, m22, m33) = (2.0, 0.3, 0.7, 0.4);
        let x = solve_mass(m11, m12, m22, m33, &[1.0, -2.0, 0.5]);
        let back = [m11 * x[0] + m12 * x[1], m12 * x[0] + m22 * x[1], m33 * x[2]];
        for (b, want) in back.iter().zip([1.0, -2.0, 0.5]) {
            assert!((b - want).abs() < 1e-12, "{back:?}");
        }
    }

    /// c = C(q, q̇) q̇ with C = β sin q2 [[−q̇2, −(q̇1 + q̇2), 0], [q̇1, 0, 0], [0, 0, 0]].
    #[test]
    fn the_coriolis_forces_are_c_of_q_and_qd_times_qd() {
        let (bs2, qd) = (0.75, [1.5, -0.5, 3.0]);
        let c = [[-qd[1], -(qd[0] + qd[1]), 0.0], [qd[0], 0.0, 0.0], [0.0; 3]];
        let want: Vec<f64> = c.iter().map(|row| bs2 * (row[0] * qd[0] + row[1] * qd[1] + row[2] * qd[2])).collect();
        assert_eq!(coriolis(bs2, &qd).to_vec(), want);
    }
}
