//! The RRP SCARA plant (docs/MODEL.md §1): mass matrix, Coriolis/centrifugal and
//! gravity terms, forward and inverse dynamics, and the RK4 integrator.

use nalgebra::{Matrix3, Vector3};

use crate::Real;
use crate::model::stages::integrate::{Dynamics, coriolis, rk4, solve_mass};

/// Gravity along −z, m/s².
pub const GRAVITY: Real = 9.81;

/// Joint-space vector (q1, q2 in rad; q3 in m) and friends.
pub type Vec3 = Vector3<Real>;

/// Physical parameters of one arm. The controller never sees `payload`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantParams {
    /// Link lengths, m.
    pub a1: Real,
    pub a2: Real,
    /// Centre-of-mass distances from the joint axes, m.
    pub lc1: Real,
    pub lc2: Real,
    /// Masses, kg; m3 is the quill on the axis at the end of link 2.
    pub m1: Real,
    pub m2: Real,
    pub m3: Real,
    /// Moments of inertia about each body's vertical axis, kg·m².
    pub i1: Real,
    pub i2: Real,
    pub i3: Real,
    /// Payload Δm3 added to m3 in M, c and G, kg.
    pub payload: Real,
    /// Viscous friction F_v per joint, N·m·s/rad (N·s/m on joint 3).
    pub friction: [Real; 3],
    /// External disturbance d(t) = offset + amplitude · sin(2π freq t), per joint.
    pub dist_offset: [Real; 3],
    pub dist_amplitude: [Real; 3],
    /// Hz.
    pub dist_freq: [Real; 3],
    /// g along −z, m/s² (acts on joint 3 only).
    pub gravity: Real,
}

impl Default for PlantParams {
    /// The paper's arm (docs/MODEL.md §1 table).
    fn default() -> Self {
        PlantParams {
            a1: 1.0,
            a2: 1.0,
            lc1: 0.5,
            lc2: 0.5,
            m1: 0.5,
            m2: 0.3,
            m3: 0.1,
            i1: 0.02,
            i2: 0.03,
            i3: 0.05,
            payload: 0.0,
            friction: [0.0; 3],
            dist_offset: [0.0; 3],
            dist_amplitude: [0.0; 3],
            dist_freq: [0.0; 3],
            gravity: GRAVITY,
        }
    }
}

/// The three distinct entries of the upper 2×2 block of M, and M33.
#[derive(Clone, Copy, Debug)]
pub struct MassMatrix {
    pub m11: Real,
    pub m12: Real,
    pub m22: Real,
    pub m33: Real,
}

impl MassMatrix {
    pub fn to_matrix(&self) -> Matrix3<Real> {
        Matrix3::new(
            self.m11, self.m12, 0.0, //
            self.m12, self.m22, 0.0, //
            0.0, 0.0, self.m33,
        )
    }

    pub fn mul(&self, v: &Vec3) -> Vec3 {
        Vec3::new(self.m11 * v.x + self.m12 * v.y, self.m12 * v.x + self.m22 * v.y, self.m33 * v.z)
    }

    /// M⁻¹ v, with the 2×2 block inverted in closed form.
    pub fn solve(&self, v: &Vec3) -> Vec3 {
        Vec3::from(solve_mass(self.m11, self.m12, self.m22, self.m33, &[v.x, v.y, v.z]))
    }
}

impl PlantParams {
    /// m3 with the payload.
    pub fn m3_total(&self) -> Real {
        self.m3 + self.payload
    }

    fn beta(&self) -> Real {
        self.a1 * (self.m2 * self.lc2 + self.m3_total() * self.a2)
    }

    pub fn mass_matrix(&self, q: &Vec3) -> MassMatrix {
        let c2 = q.y.cos();
        let m3 = self.m3_total();
        let (a1, a2, lc1, lc2) = (self.a1, self.a2, self.lc1, self.lc2);
        MassMatrix {
            m11: self.i1
                + self.i2
                + self.i3
                + self.m1 * lc1 * lc1
                + self.m2 * (a1 * a1 + lc2 * lc2 + 2.0 * a1 * lc2 * c2)
                + m3 * (a1 * a1 + a2 * a2 + 2.0 * a1 * a2 * c2),
            m12: self.i2 + self.i3 + self.m2 * (lc2 * lc2 + a1 * lc2 * c2) + m3 * (a2 * a2 + a1 * a2 * c2),
            m22: self.i2 + self.i3 + self.m2 * lc2 * lc2 + m3 * a2 * a2,
            m33: m3,
        }
    }

    /// c(q, q̇) = C(q, q̇) q̇.
    pub fn coriolis(&self, q: &Vec3, qd: &Vec3) -> Vec3 {
        Vec3::from(coriolis(self.beta() * q.y.sin(), &(*qd).into()))
    }

    pub fn gravity(&self) -> Vec3 {
        Vec3::new(0.0, 0.0, self.m3_total() * self.gravity)
    }

    pub fn disturbance(&self, t: Real) -> Vec3 {
        Vec3::from_fn(|i, _| {
            self.dist_offset[i] + self.dist_amplitude[i] * (std::f64::consts::TAU * self.dist_freq[i] * t).sin()
        })
    }

    /// Everything but M q̈ on the left of the equation of motion:
    /// c + G + F_v q̇ + d(t).
    fn bias_forces(&self, q: &Vec3, qd: &Vec3, t: Real) -> Vec3 {
        let friction = Vec3::from(self.friction).component_mul(qd);
        self.coriolis(q, qd) + self.gravity() + friction + self.disturbance(t)
    }

    /// q̈ = M⁻¹ (τ − c − G − F_v q̇ − d).
    pub fn forward_dynamics(&self, q: &Vec3, qd: &Vec3, tau: &Vec3, t: Real) -> Vec3 {
        self.mass_matrix(q).solve(&(tau - self.bias_forces(q, qd, t)))
    }

    /// τ = M q̈ + c + G + F_v q̇ + d.
    pub fn inverse_dynamics(&self, q: &Vec3, qd: &Vec3, qdd: &Vec3, t: Real) -> Vec3 {
        self.mass_matrix(q).mul(qdd) + self.bias_forces(q, qd, t)
    }

    /// ½ q̇ᵀ M q̇, J.
    pub fn kinetic_energy(&self, q: &Vec3, qd: &Vec3) -> Real {
        0.5 * qd.dot(&self.mass_matrix(q).mul(qd))
    }

    /// Advances (q, q̇) from t over `dt` with the torque held constant,
    /// in `substeps` classical RK4 steps.
    pub fn integrate(&self, state: &mut JointState, tau: &Vec3, t: Real, dt: Real, substeps: u32) {
        let h = dt / substeps as Real;
        let arm = Driven { plant: self, tau };
        for i in 0..substeps {
            let (q, qd) = rk4(state.q.into(), state.qd.into(), t + i as Real * h, h, &arm);
            (state.q, state.qd) = (Vec3::from(q), Vec3::from(qd));
        }
    }
}

/// The arm under a held torque, as the integrator sees it.
struct Driven<'a> {
    plant: &'a PlantParams,
    tau: &'a Vec3,
}

impl Dynamics<Real> for Driven<'_> {
    #[inline(always)]
    fn accel(&self, _: usize, t: Real, q: &[Real; 3], qd: &[Real; 3]) -> [Real; 3] {
        self.plant.forward_dynamics(&Vec3::from(*q), &Vec3::from(*qd), self.tau, t).into()
    }
}

/// The true joint state of one arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointState {
    pub q: Vec3,
    pub qd: Vec3,
}

impl JointState {
    pub fn is_finite(&self) -> bool {
        self.q.iter().chain(self.qd.iter()).all(|x| x.is_finite())
    }
}
