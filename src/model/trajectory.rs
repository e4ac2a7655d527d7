//! The task-space references (docs/MODEL.md §3): the paper's sphere and a
//! pick-and-place cycle through waypoints; the closed-form inverse
//! kinematics and analytic joint velocities and accelerations.

use serde::{Deserialize, Serialize};

use crate::Real;
use crate::model::plant::Vec3;

/// A path on a sphere: X = R sin θ cos ϑ + x0, Y = R sin θ sin ϑ + y0,
/// Z = R cos θ + z0 with θ = θ0 + ω_θ t and ϑ = ϑ0 + ω_ϑ t.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sphere {
    /// R, m.
    pub radius: Real,
    /// (x0, y0, z0), m.
    pub center: [Real; 3],
    /// θ0, rad.
    pub theta0: Real,
    /// ϑ0, rad.
    pub phi0: Real,
    /// ω_θ, rad/s.
    pub omega_theta: Real,
    /// ω_ϑ, rad/s.
    pub omega_phi: Real,
}

impl Default for Sphere {
    /// The paper's path (docs/MODEL.md §3).
    fn default() -> Self {
        Sphere {
            radius: 0.3,
            center: [1.0, 0.6, 0.5],
            theta0: std::f64::consts::FRAC_PI_4,
            phi0: 0.0,
            omega_theta: 0.4,
            omega_phi: 1.0,
        }
    }
}

/// Position, velocity and acceleration in task space at one time.
#[derive(Clone, Copy, Debug)]
pub struct TaskPoint {
    pub p: Vec3,
    pub v: Vec3,
    pub a: Vec3,
}

impl Sphere {
    pub fn task(&self, t: Real) -> TaskPoint {
        let (r, [x0, y0, z0]) = (self.radius, self.center);
        let (wt, wp) = (self.omega_theta, self.omega_phi);
        let (st, ct) = (self.theta0 + wt * t).sin_cos();
        let (sp, cp) = (self.phi0 + wp * t).sin_cos();
        TaskPoint {
            p: Vec3::new(r * st * cp + x0, r * st * sp + y0, r * ct + z0),
            v: Vec3::new(r * (wt * ct * cp - wp * st * sp), r * (wt * ct * sp + wp * st * cp), -r * wt * st),
            a: Vec3::new(
                r * (-(wt * wt + wp * wp) * st * cp - 2.0 * wt * wp * ct * sp),
                r * (-(wt * wt + wp * wp) * st * sp + 2.0 * wt * wp * ct * cp),
                -r * wt * wt * ct,
            ),
        }
    }
}

/// Forward kinematics: joint position to (X, Y, Z).
pub fn forward_kinematics(a1: Real, a2: Real, q: &Vec3) -> Vec3 {
    let q12 = q.x + q.y;
    Vec3::new(a1 * q.x.cos() + a2 * q12.cos(), a1 * q.x.sin() + a2 * q12.sin(), q.z)
}

/// Closed-form inverse kinematics, elbow q2 > 0; q1 in (−π, π].
pub fn inverse_kinematics(a1: Real, a2: Real, p: &Vec3) -> Vec3 {
    let d = (p.x * p.x + p.y * p.y - a1 * a1 - a2 * a2) / (2.0 * a1 * a2);
    let q2 = d.acos();
    let q1 = p.y.atan2(p.x) - (a2 * q2.sin()).atan2(a1 + a2 * q2.cos());
    Vec3::new(q1, q2, p.z)
}

/// A pick-and-place cycle (docs/MODEL.md §3.6): hold each task-space
/// waypoint for `dwell` s, then move to the next in `segment_time` s on a
/// quintic (minimum-jerk) blend in joint space between the IK solutions,
/// from the last back to the first, over and over.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Waypoints {
    /// (x, y, z) of each waypoint, m.
    pub points: Vec<[Real; 3]>,
    /// Time of each move, s (> 0).
    pub segment_time: Real,
    /// Time held at each waypoint before moving on, s (≥ 0).
    pub dwell: Real,
}

/// A task-space reference.
#[derive(Clone, Debug, PartialEq)]
pub enum TaskPath {
    Sphere(Sphere),
    Waypoints(Waypoints),
}

impl From<Sphere> for TaskPath {
    fn from(s: Sphere) -> TaskPath {
        TaskPath::Sphere(s)
    }
}

/// The minimum-jerk blend s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on τ ∈ [0, 1] with its
/// first and second derivatives in τ: s, ṡ and s̈ are 0 at both ends but
/// s(1) = 1, so position, velocity and acceleration are continuous.
pub fn minimum_jerk(tau: Real) -> (Real, Real, Real) {
    let t2 = tau * tau;
    let s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
    let ds = t2 * (30.0 + tau * (-60.0 + 30.0 * tau));
    let dds = tau * (60.0 + tau * (-180.0 + 120.0 * tau));
    (s, ds, dds)
}

/// The waypoints in joint space: Q_0 … Q_n, Q_n = Q_0, each q1 but the
/// last unwrapped to its predecessor's branch. The last move goes back to
/// Q_0 itself, the way it came round, so q1 stays within one turn over any
/// number of laps (as joint 1's stops would make a real arm do) and the
/// nets never see a q1 laps away from the one they learned.
#[derive(Clone, Debug)]
struct JointCycle {
    q: Vec<Vec3>,
    segment_time: Real,
    dwell: Real,
}

impl JointCycle {
    fn at(&self, a1: Real, a2: Real, t: Real) -> JointRef {
        let n = self.q.len() - 1;
        let period = self.dwell + self.segment_time;
        let s = (t / period).floor().max(0.0);
        let local = t - s * period;
        let i = (s as usize) % n;
        let (from, to) = (self.q[i], self.q[i + 1]);
        let (q, qd, qdd) = if local < self.dwell {
            (from, Vec3::zeros(), Vec3::zeros())
        } else {
            let big_t = self.segment_time;
            let (b, db, ddb) = minimum_jerk(((local - self.dwell) / big_t).min(1.0));
            let d = to - from;
            (from + d * b, d * (db / big_t), d * (ddb / (big_t * big_t)))
        };
        JointRef { q, qd, qdd, xyz: forward_kinematics(a1, a2, &q) }
    }
}

/// Where a reference's rows come from.
#[derive(Clone, Debug)]
enum Source {
    Sphere(Sphere),
    Cycle(JointCycle),
}

/// Joint reference at one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointRef {
    pub q: Vec3,
    pub qd: Vec3,
    pub qdd: Vec3,
    /// FK(q), m.
    pub xyz: Vec3,
}

/// The joint-space reference, one row per control step k = 0 … K−1.
#[derive(Clone, Debug)]
pub struct Reference {
    pub ts: Real,
    pub rows: Vec<JointRef>,
    /// The path, for engines that need it between control steps.
    source: Source,
    pub a1: Real,
    pub a2: Real,
}

/// The path leaves the reachable annulus.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the path leaves the workspace at t = {time} s: planar radius {radius:.4} m is outside [{min:.2}, {max:.2}] m")]
pub struct OutsideWorkspace {
    pub time: Real,
    pub radius: Real,
    pub min: Real,
    pub max: Real,
}

/// q̇ = J⁻¹ ẋ and q̈ = J⁻¹ (ẍ − J̇ q̇) for the planar part; joint 3 follows Z.
pub fn joint_reference(a1: Real, a2: Real, tp: &TaskPoint, q: Vec3) -> JointRef {
    let (s1, c1) = q.x.sin_cos();
    let (s12, c12) = (q.x + q.y).sin_cos();
    let (j11, j12) = (-a1 * s1 - a2 * s12, -a2 * s12);
    let (j21, j22) = (a1 * c1 + a2 * c12, a2 * c12);
    let det = j11 * j22 - j12 * j21;
    let solve = |b1: Real, b2: Real| ((j22 * b1 - j12 * b2) / det, (j11 * b2 - j21 * b1) / det);
    let (qd1, qd2) = solve(tp.v.x, tp.v.y);
    let w12 = qd1 + qd2;
    // J̇ q̇.
    let jdq1 = -a1 * c1 * qd1 * qd1 - a2 * c12 * w12 * w12;
    let jdq2 = -a1 * s1 * qd1 * qd1 - a2 * s12 * w12 * w12;
    let (qdd1, qdd2) = solve(tp.a.x - jdq1, tp.a.y - jdq2);
    JointRef {
        q,
        qd: Vec3::new(qd1, qd2, tp.v.z),
        qdd: Vec3::new(qdd1, qdd2, tp.a.z),
        xyz: forward_kinematics(a1, a2, &q),
    }
}

/// Half-width of the margin kept from the workspace boundary, m.
pub const WORKSPACE_MARGIN: Real = 0.05;

/// The planar radii a path may use: the annulus [|a1 − a2|, a1 + a2] less
/// the margin.
fn reachable(a1: Real, a2: Real) -> (Real, Real) {
    ((a1 - a2).abs() + WORKSPACE_MARGIN, a1 + a2 - WORKSPACE_MARGIN)
}

/// `angle` moved by the multiple of 2π that brings it nearest `prev` (q1
/// kept continuous).
fn nearest_branch(angle: Real, prev: Real) -> Real {
    angle + std::f64::consts::TAU * ((prev - angle) / std::f64::consts::TAU).round()
}

impl Reference {
    /// Samples the path at t_k = k t_s for k = 0 … steps−1, unwrapping q1
    /// so it is continuous. Refuses a path whose planar radius leaves
    /// [|a1 − a2| + 0.05, a1 + a2 − 0.05]: a sphere at any sample, a cycle at
    /// any waypoint (between two, r depends on q2 alone, which the blend
    /// moves monotonically, so r stays between the ends' radii).
    pub fn build(path: &TaskPath, a1: Real, a2: Real, ts: Real, steps: usize) -> Result<Reference, OutsideWorkspace> {
        match path {
            TaskPath::Sphere(sphere) => Reference::sphere(sphere, a1, a2, ts, steps),
            TaskPath::Waypoints(w) => Reference::cycle(w, a1, a2, ts, steps),
        }
    }

    fn sphere(sphere: &Sphere, a1: Real, a2: Real, ts: Real, steps: usize) -> Result<Reference, OutsideWorkspace> {
        let (min, max) = reachable(a1, a2);
        let mut rows = Vec::with_capacity(steps);
        let mut prev_q1: Option<Real> = None;
        for k in 0..steps {
            let t = k as Real * ts;
            let tp = sphere.task(t);
            let radius = tp.p.x.hypot(tp.p.y);
            if !(min..=max).contains(&radius) {
                return Err(OutsideWorkspace { time: t, radius, min, max });
            }
            let mut q = inverse_kinematics(a1, a2, &tp.p);
            if let Some(prev) = prev_q1 {
                q.x = nearest_branch(q.x, prev);
            }
            prev_q1 = Some(q.x);
            rows.push(joint_reference(a1, a2, &tp, q));
        }
        Ok(Reference { ts, rows, source: Source::Sphere(*sphere), a1, a2 })
    }

    fn cycle(w: &Waypoints, a1: Real, a2: Real, ts: Real, steps: usize) -> Result<Reference, OutsideWorkspace> {
        let (min, max) = reachable(a1, a2);
        let period = w.dwell + w.segment_time;
        let mut q: Vec<Vec3> = Vec::with_capacity(w.points.len() + 1);
        for (i, p) in w.points.iter().enumerate() {
            let p = Vec3::from(*p);
            let radius = p.x.hypot(p.y);
            if !(min..=max).contains(&radius) {
                return Err(OutsideWorkspace { time: i as Real * period, radius, min, max });
            }
            let mut qi = inverse_kinematics(a1, a2, &p);
            if let Some(prev) = q.last() {
                qi.x = nearest_branch(qi.x, prev.x);
            }
            q.push(qi);
        }
        q.push(q[0]);
        let cycle = JointCycle { q, segment_time: w.segment_time, dwell: w.dwell };
        let rows = (0..steps).map(|k| cycle.at(a1, a2, k as Real * ts)).collect();
        Ok(Reference { ts, rows, source: Source::Cycle(cycle), a1, a2 })
    }
}

impl Reference {
    /// The joint reference at any time t in [0, (K − 1) t_s], q1 unwrapped to
    /// the branch of the control step at or before t.
    pub fn at(&self, t: Real) -> JointRef {
        let sphere = match &self.source {
            Source::Sphere(s) => s,
            Source::Cycle(c) => return c.at(self.a1, self.a2, t),
        };
        let k = ((t / self.ts).floor().max(0.0) as usize).min(self.rows.len() - 1);
        let tp = sphere.task(t);
        let mut q = inverse_kinematics(self.a1, self.a2, &tp.p);
        let prev = self.rows[k].q.x;
        q.x = nearest_branch(q.x, prev);
        joint_reference(self.a1, self.a2, &tp, q)
    }
}
