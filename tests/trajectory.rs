use scara_mc::model::plant::Vec3;
use scara_mc::model::trajectory::{Reference, Sphere, forward_kinematics, inverse_kinematics};

const TS: f64 = 0.01;

#[test]
fn forward_kinematics_inverts_inverse_kinematics_on_the_path() {
    let sphere = Sphere::default();
    let r = Reference::build(&sphere, 1.0, 1.0, TS, 1000).unwrap();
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
            },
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
    let r = Reference::build(&sphere, 1.0, 0.8, TS, 2000).unwrap();
    for w in r.rows.windows(2) {
        assert!((w[1].q.x - w[0].q.x).abs() < 0.05);
    }
    assert!(r.rows.last().unwrap().q.x - r.rows[0].q.x > 15.0, "three turns accumulate");
}

#[test]
fn a_path_leaving_the_workspace_is_refused_with_its_time() {
    // Centre 1.8 m out with R = 0.3: the planar radius passes 1.95 m.
    let sphere = Sphere { center: [1.8, 0.0, 0.5], ..Sphere::default() };
    let err = Reference::build(&sphere, 1.0, 1.0, TS, 1000).unwrap_err();
    assert!(err.radius > 1.95);
    assert!(err.time >= 0.0 && err.time < 10.0);
    assert!(err.to_string().contains("leaves the workspace at t ="));
}
