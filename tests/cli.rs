use std::process::Command;

use scara_mc::model::plant::{PlantParams, Vec3};

use crate::{repo, scratch};

fn scara() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_scara-mc"));
    c.current_dir(repo());
    c
}

#[test]
fn dynamics_command_writes_inverse_dynamics_and_the_mass_matrix() {
    let dir = scratch("cli_dynamics");
    let input = dir.join("in.csv");
    std::fs::write(
        &input,
        "q1,q2,q3,qd1,qd2,qd3,qdd1,qdd2,qdd3\n0.1,0.7,0.3,1.0,-0.5,0.2,2.0,-1.0,0.5\n-2,2.5,0,0,0,0,0,0,0\n",
    )
    .unwrap();
    let output = dir.join("out.csv");
    let st = scara().args(["dynamics", "--input"]).arg(&input).arg("--output").arg(&output).status().unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(&output).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "q1,q2,q3,qd1,qd2,qd3,qdd1,qdd2,qdd3,tau1,tau2,tau3,M11,M12,M13,M22,M23,M33");
    let p = PlantParams::default();
    for line in lines {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        assert_eq!(v.len(), 18);
        let q = Vec3::new(v[0], v[1], v[2]);
        let tau = p.inverse_dynamics(&q, &Vec3::new(v[3], v[4], v[5]), &Vec3::new(v[6], v[7], v[8]), 0.0);
        assert_eq!(&v[9..12], tau.as_slice(), "full precision round trip");
        // M22 and M33 are constant: I2 + I3 + m2 lc2² + m3 a2² and m3.
        assert!((v[15] - (0.03 + 0.05 + 0.3 * 0.25 + 0.1)).abs() < 1e-15);
        assert_eq!((v[14], v[16], v[17]), (0.0, 0.0, 0.1));
    }
    // A bad file is refused with its line and column.
    std::fs::write(&input, "q1,q2,q3,qd1,qd2,qd3,qdd1,qdd2,qdd3\n0,0,0,0,0,x,0,0,0\n").unwrap();
    let out = scara().args(["dynamics", "--input"]).arg(&input).arg("--output").arg(&output).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 2") && err.contains("`qd3`"), "{err}");
}

#[test]
fn trajectory_command_writes_one_row_per_control_step() {
    let dir = scratch("cli_trajectory");
    let output = dir.join("traj.csv");
    let st = scara().args(["trajectory", "studies/paper.toml", "--output"]).arg(&output).status().unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(&output).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "t,q1,q2,q3,qd1,qd2,qd3,qdd1,qdd2,qdd3,X,Y,Z");
    assert_eq!(lines.len(), 1001);
    let first: Vec<f64> = lines[1].split(',').map(|x| x.parse().unwrap()).collect();
    // t = 0: θ = π/4, ϑ = 0, so X = 0.3 sin(π/4) + 1, Y = 0.6, Z = 0.3 cos(π/4) + 0.5.
    let s = std::f64::consts::FRAC_1_SQRT_2;
    assert!((first[10] - (0.3 * s + 1.0)).abs() < 1e-12);
    assert!((first[11] - 0.6).abs() < 1e-12);
    assert!((first[12] - (0.3 * s + 0.5)).abs() < 1e-12);
    assert_eq!(first[3], first[12], "q3 = Z");
}

#[test]
fn run_command_prints_the_summary_and_refuses_a_bad_study() {
    let dir = scratch("cli_run");
    let out = scara().args(["run", "studies/paper.toml", "--quiet", "--out"]).arg(dir.join("paper")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    for case in ["Case 1", "Case 2", "Case 3"] {
        assert!(stdout.contains(case), "{stdout}");
    }
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[study]\nseed = 1\n[detector]\nh = 0\n").unwrap();
    let out = scara().args(["run", "--out"]).arg(dir.join("bad")).arg(&bad).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("field `detector.h`: must be at least 1"), "{err}");
    assert!(!dir.join("bad").exists(), "nothing runs on a bad file");
}
