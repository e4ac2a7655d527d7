use nalgebra::Vector3;
use rand::{RngExt, SeedableRng, rngs::StdRng};
use scara_mc::model::plant::{JointState, PlantParams, Vec3};

fn random_state(rng: &mut StdRng) -> (Vec3, Vec3) {
    let q = Vector3::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0), rng.random_range(-1.0..1.0));
    let qd = Vector3::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0), rng.random_range(-1.0..1.0));
    (q, qd)
}

/// Kinetic energy from the bodies' own velocities (independent of M).
fn kinetic_energy_from_bodies(p: &PlantParams, q: &Vec3, qd: &Vec3) -> f64 {
    let (s1, c1) = q.x.sin_cos();
    let (s12, c12) = (q.x + q.y).sin_cos();
    let w1 = qd.x;
    let w12 = qd.x + qd.y;
    let m3 = p.m3 + p.payload;
    // Link 1 centre of mass: lc1 (c1, s1).
    let t1 = 0.5 * p.m1 * (p.lc1 * w1).powi(2) + 0.5 * p.i1 * w1 * w1;
    // Link 2 centre of mass: a1 (c1, s1) + lc2 (c12, s12).
    let v2 = (-p.a1 * s1 * w1 - p.lc2 * s12 * w12, p.a1 * c1 * w1 + p.lc2 * c12 * w12);
    let t2 = 0.5 * p.m2 * (v2.0 * v2.0 + v2.1 * v2.1) + 0.5 * p.i2 * w12 * w12;
    // Quill: a1 (c1, s1) + a2 (c12, s12), moving along z, turning with link 2.
    let v3 = (-p.a1 * s1 * w1 - p.a2 * s12 * w12, p.a1 * c1 * w1 + p.a2 * c12 * w12);
    let t3 = 0.5 * m3 * (v3.0 * v3.0 + v3.1 * v3.1 + qd.z * qd.z) + 0.5 * p.i3 * w12 * w12;
    t1 + t2 + t3
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_on_random_states() {
    let mut rng = StdRng::seed_from_u64(1);
    for payload in [0.0, 0.2] {
        let p = PlantParams { payload, ..PlantParams::default() };
        for _ in 0..1000 {
            let (q, _) = random_state(&mut rng);
            let m = p.mass_matrix(&q).to_matrix();
            assert_eq!(m, m.transpose());
            let eig = m.symmetric_eigen().eigenvalues;
            assert!(eig.iter().all(|&l| l > 0.0), "eigenvalues {eig:?} at q = {q:?}");
        }
    }
}

#[test]
fn mass_matrix_matches_kinetic_energy_of_the_bodies() {
    let mut rng = StdRng::seed_from_u64(2);
    let p = PlantParams { payload: 0.07, ..PlantParams::default() };
    for _ in 0..1000 {
        let (q, qd) = random_state(&mut rng);
        let t = kinetic_energy_from_bodies(&p, &q, &qd);
        assert!((p.kinetic_energy(&q, &qd) - t).abs() <= 1e-12 * t.max(1.0));
    }
}

#[test]
fn coriolis_vector_follows_from_the_mass_matrix() {
    // c = Ṁ q̇ − ½ ∂(q̇ᵀ M q̇)/∂q, with the derivatives by central differences.
    let mut rng = StdRng::seed_from_u64(3);
    let p = PlantParams::default();
    let h = 1e-6;
    for _ in 0..200 {
        let (q, qd) = random_state(&mut rng);
        let m_at = |q: Vec3| p.mass_matrix(&q).to_matrix();
        let mdot = (m_at(q + qd * h) - m_at(q - qd * h)) / (2.0 * h);
        let mut grad = Vec3::zeros();
        for i in 0..3 {
            let mut e = Vec3::zeros();
            e[i] = h;
            grad[i] = (qd.dot(&(m_at(q + e) * qd)) - qd.dot(&(m_at(q - e) * qd))) / (2.0 * h);
        }
        let expected = mdot * qd - grad * 0.5;
        let c = p.coriolis(&q, &qd);
        assert!((c - expected).norm() < 1e-7, "c = {c:?}, from M: {expected:?}");
    }
}

#[test]
fn inverse_then_forward_dynamics_returns_the_acceleration() {
    let mut rng = StdRng::seed_from_u64(4);
    let p = PlantParams {
        payload: 0.05,
        friction: [0.1, 0.2, 0.3],
        dist_offset: [0.01, -0.02, 0.03],
        dist_amplitude: [0.1, 0.1, 0.1],
        dist_freq: [1.0, 2.0, 3.0],
        ..PlantParams::default()
    };
    for _ in 0..1000 {
        let (q, qd) = random_state(&mut rng);
        let qdd = Vec3::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
        let t = rng.random_range(0.0..10.0);
        let tau = p.inverse_dynamics(&q, &qd, &qdd, t);
        let back = p.forward_dynamics(&q, &qd, &tau, t);
        assert!((back - qdd).norm() <= 1e-11 * qdd.norm().max(1.0), "{back:?} vs {qdd:?}");
    }
}

/// With τ = G, no friction and no disturbance, the arm is force-free: its
/// kinetic energy ½ q̇ᵀ M q̇ is a constant of motion. RK4 with 1 ms steps
/// keeps it to 1e-9 relative over 10 s.
#[test]
fn rk4_conserves_energy_under_gravity_compensation() {
    let p = PlantParams::default();
    let mut s = JointState { q: Vec3::new(0.3, 1.1, 0.2), qd: Vec3::new(1.5, -2.0, 0.4) };
    let e0 = p.kinetic_energy(&s.q, &s.qd);
    let tau = p.gravity();
    let mut worst: f64 = 0.0;
    for k in 0..1000 {
        p.integrate(&mut s, &tau, k as f64 * 0.01, 0.01, 10);
        worst = worst.max((p.kinetic_energy(&s.q, &s.qd) - e0).abs() / e0);
    }
    assert!(worst < 1e-9, "relative energy drift {worst:e}");
    // The quill moves at constant speed: q̈3 = 0 exactly under τ3 = m3 g.
    assert!((s.q.z - (0.2 + 0.4 * 10.0)).abs() < 1e-9);
}
