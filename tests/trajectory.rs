use scara_mc::model::plant::Vec3;
use scara_mc::model::trajectory::{
    Reference, Sphere, TaskPath, Waypoints, forward_kinematics, inverse_kinematics, minimum_jerk,
};

const TS: f64 = 0.01;

#[test]
fn forward_kinematics_inverts_inverse_kinematics_on_the_path() {
    let sphere = Sphere::default();
    let r = Reference::build(&sphere.into(), 1.0, 1.0, TS, 1000).unwrap();
    for (k, row) in r.rows.iter().enumerate() {
        let p = sphere.task(k as f64 * TS).p;
        assert!((forward_kinematics(1.0, 1.0, &row.q) - p).norm() < 1e-12, "step {k}");
        assert!((row.xyz - p).norm() < 1e-12);
        assert!(row.q.y > 0.0, "elbow q2 > 0");
        let again = inverse_kinematics(1.0, 1.0, &p);
        assert!((again.y - row.q.y).abs() < 1e-12);
    }
}

#[test]
fn analytic_joint_rates_agree_with_finite_differences() {
    // Central differences of the sampled reference itself at h = 1e-4 s:
    // truncation error ~ h² q''' ≈ 1e-8, so 1e-6 is a safe bound.
    let sphere = Sphere::default();
    let h = 1e-4;
    for i in 1..200 {
        let t = i as f64 * 0.05;
        let r = Reference::build(
            &Sphere {
                theta0: sphere.theta0 + sphere.omega_theta * (t - h),
                phi0: sphere.phi0 + sphere.omega_phi * (t - h),
                ..sphere
            }
            .into(),
            1.0,
            1.0,
            h,
            3,
        )
        .unwrap();
        let [a, b, c] = [r.rows[0], r.rows[1], r.rows[2]];
        let qd_fd: Vec3 = (c.q - a.q) / (2.0 * h);
        let qdd_fd: Vec3 = (c.q - b.q * 2.0 + a.q) / (h * h);
        assert!((b.qd - qd_fd).norm() < 1e-6, "t = {t}: {:?} vs {:?}", b.qd, qd_fd);
        assert!((b.qdd - qdd_fd).norm() < 1e-3, "t = {t}: {:?} vs {:?}", b.qdd, qdd_fd);
        let qdd_from_rates = (c.qd - a.qd) / (2.0 * h);
        assert!((b.qdd - qdd_from_rates).norm() < 1e-6, "t = {t}");
    }
}

#[test]
fn q1_is_unwrapped_to_stay_continuous() {
    // A circle around the base: atan2 jumps by 2π once a turn, q1 must not.
    let sphere = Sphere {
        radius: 0.4,
        center: [0.0, 0.0, 0.5],
        theta0: std::f64::consts::FRAC_PI_2,
        phi0: 3.0,
        omega_theta: 0.0,
        omega_phi: 1.0,
    };
    let r = Reference::build(&sphere.into(), 1.0, 0.8, TS, 2000).unwrap();
    for w in r.rows.windows(2) {
        assert!((w[1].q.x - w[0].q.x).abs() < 0.05);
    }
    assert!(r.rows.last().unwrap().q.x - r.rows[0].q.x > 15.0, "three turns accumulate");
}

#[test]
fn a_path_leaving_the_workspace_is_refused_with_its_time() {
    // Centre 1.8 m out with R = 0.3: the planar radius passes 1.95 m.
    let sphere = Sphere { center: [1.8, 0.0, 0.5], ..Sphere::default() };
    let err = Reference::build(&sphere.into(), 1.0, 1.0, TS, 1000).unwrap_err();
    assert!(err.radius > 1.95);
    assert!(err.time >= 0.0 && err.time < 10.0);
    assert!(err.to_string().contains("leaves the workspace at t ="));
}

/// A pick-and-place cycle on a non-default arm: four waypoints, one of them
/// across the base's x axis so q1 must be unwrapped.
fn cycle() -> (Waypoints, Reference) {
    let w = Waypoints {
        points: vec![[1.1, 0.4, 0.3], [0.6, 0.9, 0.1], [-0.5, 0.9, 0.2], [0.9, -0.5, 0.35]],
        segment_time: 0.8,
        dwell: 0.3,
    };
    let r = Reference::build(&TaskPath::Waypoints(w.clone()), 0.9, 0.75, TS, 1200).unwrap();
    (w, r)
}

#[test]
fn the_minimum_jerk_blend_is_the_closed_form_quintic() {
    // s(τ) = 10τ³ − 15τ⁴ + 6τ⁵: ends 0 and 1 with zero slope and curvature.
    for (tau, want) in [(0.0, 0.0), (0.5, 0.5), (1.0, 1.0), (0.25, 10.0 / 64.0 - 15.0 / 256.0 + 6.0 / 1024.0)] {
        assert!((minimum_jerk(tau).0 - want).abs() < 1e-15, "s({tau})");
    }
    for tau in [0.0, 1.0] {
        let (_, ds, dds) = minimum_jerk(tau);
        assert!(ds.abs() < 1e-12 && dds.abs() < 1e-12);
    }
    assert!((minimum_jerk(0.5).1 - 1.875).abs() < 1e-12, "peak slope 15/8");
}

#[test]
fn a_cycle_holds_each_waypoint_and_reaches_the_next_on_time() {
    let (w, r) = cycle();
    let period = w.dwell + w.segment_time;
    for lap in 0..2 {
        for (i, p) in w.points.iter().enumerate() {
            let t_arrive = (lap * w.points.len() + i) as f64 * period;
            for t in [t_arrive, t_arrive + 0.5 * w.dwell, t_arrive + w.dwell - 1e-9] {
                let j = r.at(t);
                let xyz = forward_kinematics(0.9, 0.75, &j.q);
                assert!((xyz - Vec3::from(*p)).norm() < 1e-9, "lap {lap} waypoint {i} at t = {t}: {xyz:?}");
                assert!(j.qd.norm() < 1e-6 && j.qdd.norm() < 1e-5, "held still at t = {t}");
            }
        }
    }
    // Rows are the same function on the control grid.
    for (k, row) in r.rows.iter().enumerate().step_by(37) {
        assert_eq!(*row, r.at(k as f64 * TS));
    }
}

#[test]
fn a_cycle_velocity_and_acceleration_are_the_derivatives_of_its_position() {
    let (_, r) = cycle();
    let e = 1e-5;
    for i in 0..400 {
        let t = 0.01 + i as f64 * 0.0237;
        let (a, b, c) = (r.at(t - e), r.at(t), r.at(t + e));
        let qd = (c.q - a.q) / (2.0 * e);
        let qdd = (c.q - 2.0 * b.q + a.q) / (e * e);
        assert!((qd - b.qd).norm() < 1e-6 * (1.0 + b.qd.norm()), "q̇ at t = {t}: {:?} vs {:?}", b.qd, qd);
        assert!((qdd - b.qdd).norm() < 2e-3 * (1.0 + b.qdd.norm()), "q̈ at t = {t}: {:?} vs {:?}", b.qdd, qdd);
        let vd = (c.qd - a.qd) / (2.0 * e);
        assert!((vd - b.qdd).norm() < 1e-5 * (1.0 + b.qdd.norm()), "q̈ = d q̇/dt at t = {t}");
        assert!((b.xyz - forward_kinematics(0.9, 0.75, &b.q)).norm() < 1e-15);
    }
    // q1 stays continuous through the waypoint behind the base: no 2π jump.
    for k in 1..r.rows.len() {
        assert!((r.rows[k].q.x - r.rows[k - 1].q.x).abs() < 0.2, "q1 jumps at step {k}");
    }
}

#[test]
fn a_waypoint_out_of_reach_is_refused_with_its_radius() {
    let w = Waypoints { points: vec![[1.1, 0.4, 0.3], [1.7, 0.2, 0.1]], segment_time: 1.0, dwell: 0.0 };
    let e = Reference::build(&TaskPath::Waypoints(w), 0.9, 0.75, TS, 100).unwrap_err();
    assert!((e.radius - 1.7f64.hypot(0.2)).abs() < 1e-12 && e.time == 1.0, "{e}");
}

#[test]
fn a_cycle_round_the_base_comes_back_the_way_it_went() {
    // Three waypoints 120° apart: the nearest branch would wind q1 by 2π
    // a lap; the last move returns to Q_0 itself instead.
    let points = [0.0f64, 2.1, 4.2].map(|a| [1.2 * a.cos(), 1.2 * a.sin(), 0.2]).to_vec();
    let w = Waypoints { points, segment_time: 0.5, dwell: 0.1 };
    let r = Reference::build(&TaskPath::Waypoints(w), 0.9, 0.75, TS, 3000).unwrap();
    let q0 = r.rows[0].q;
    for lap in 1..10 {
        assert_eq!(r.rows[lap * 180].q, q0, "lap {lap} starts where the first did");
    }
    let (lo, hi) = r.rows.iter().fold((f64::MAX, f64::MIN), |(lo, hi), row| (lo.min(row.q.x), hi.max(row.q.x)));
    assert!(hi - lo < std::f64::consts::TAU, "q1 within one turn over ten laps: [{lo}, {hi}]");
}
