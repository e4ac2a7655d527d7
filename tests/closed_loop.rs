use scara_mc::engine::reference::{self as sim, StepRecord};
use scara_mc::model::controller::SwitchRule;
use scara_mc::model::faults::{FaultKind, first_step_at};
use scara_mc::model::instance::{Generator, Instance, Outcome};
use scara_mc::study::Study;

use crate::repo;

fn paper() -> Study {
    Study::load(&repo().join("studies/paper.toml")).unwrap()
}

fn run_traced(study: &Study, inst: &Instance) -> (Outcome, Vec<StepRecord>) {
    let mut rows = Vec::new();
    let out = sim::simulate(inst, &study.context, Some(&mut |r: &StepRecord| rows.push(*r)));
    (out, rows)
}

/// Case 1 (no fault, K1): after the 0.5 s start-up the true task-space error
/// stays below 1 cm and its RMS below 3 mm.
#[test]
fn fault_free_closed_loop_with_the_paper_gains_tracks() {
    let study = paper();
    let case1 = study.instance(0);
    assert_eq!(case1.fault.kind, FaultKind::None);
    let (out, rows) = run_traced(&study, &case1);
    assert!(!out.diverged);
    let worst = rows
        .iter()
        .filter(|r| r.t >= 0.5)
        .map(|r| (r.reference.xyz - scara_mc::model::trajectory::forward_kinematics(1.0, 1.0, &r.truth.q)).norm())
        .fold(0.0, f64::max);
    assert!(worst < 0.01, "peak task-space error {worst} m");
    assert!(out.rms_err_pre[3].unwrap() < 3e-3 && out.rms_err_post[3].unwrap() < 3e-3, "{out:?}");
    assert!(!out.false_alarm && out.alarm_step.is_none(), "no alarm in the noise-free fault-free case");
}

#[test]
fn parallel_generator_with_window_one_is_the_series_parallel_one() {
    let study = paper();
    let mut a = study.instance(2);
    a.noise_sigma = [1e-4; 3];
    let mut b = a;
    a.generator = Generator::SeriesParallel;
    b.generator = Generator::Parallel;
    b.window = 1;
    assert_eq!(run_traced(&study, &a).0, run_traced(&study, &b).0);
    // A longer window changes the residual, hence the outcome differs in general.
    b.window = 50;
    let (_, ra) = run_traced(&study, &a);
    let (_, rb) = run_traced(&study, &b);
    assert_ne!(ra[60].residual, rb[60].residual);
}

/// A 0.01 rad bias with the increment net and h = 1 fires exactly at the
/// onset step (the residual jumps by the bias), naming the faulty joint; the
/// alarm switches τ_k of that very step.
#[test]
fn a_large_bias_fires_at_its_onset_step_and_switches_that_steps_torque() {
    let text = std::fs::read_to_string(repo().join("studies/paper.toml")).unwrap();
    let text = text
        .replace("builtin:absolute", "builtin:increment")
        .replace("h = 3", "h = 1")
        .replace("magnitude = 1.7453292519943295e-4", "magnitude = 0.01")
        .replace("joints = [1, 2]", "joints = [2]");
    let study = Study::from_text(&text, "bias.toml", &repo().join("studies"), "bias").unwrap();
    let switching = study.instance(2);
    let mut never = switching;
    never.gains.switching = SwitchRule::Never;
    let k_f = first_step_at(5.0, 0.01);
    let (out, rows_s) = run_traced(&study, &switching);
    assert_eq!(out.alarm_step, Some(k_f));
    assert_eq!(out.isolated_joint, Some(2));
    assert_eq!(out.isolation_correct, Some(true));
    assert!(out.detected && !out.false_alarm);
    assert!(out.detection_delay.unwrap().abs() < 1e-12);
    assert_eq!(out.switch_step, Some(k_f));
    let (_, rows_n) = run_traced(&study, &never);
    for k in 0..k_f as usize {
        assert_eq!(rows_s[k].tau, rows_n[k].tau, "step {k} is before the alarm");
    }
    let k = k_f as usize;
    assert_ne!(rows_s[k].tau, rows_n[k].tau, "τ_k at the alarm step uses K2");
    assert!(rows_s[k].switched && !rows_n[k].switched);
}

#[test]
fn a_stuck_sensor_holds_its_last_measurement() {
    let study = paper();
    let mut inst = study.instance(1);
    inst.fault.kind = FaultKind::Stuck;
    inst.fault.joint_mask = 0b100;
    inst.noise_sigma = [1e-4; 3];
    let (_, rows) = run_traced(&study, &inst);
    let k_f = inst.fault.onset_step as usize;
    let held = rows[k_f - 1].qm.z;
    assert!(rows[k_f..].iter().all(|r| r.qm.z == held));
    assert!(rows[k_f..].iter().all(|r| r.qdm.z == 0.0 || r.k as usize == k_f));
    assert_ne!(rows[k_f + 1].qm.x, rows[k_f].qm.x, "the healthy joints keep moving");
}

/// γ = 1 on the quill leaves it to gravity: it falls 1 m behind its path in
/// about √(2 / g) ≈ 0.45 s, and the run is marked diverged there with its
/// post-fault and torque columns null.
#[test]
fn losing_the_quill_actuator_diverges_and_nulls_the_post_columns() {
    let study = paper();
    let mut inst = study.instance(1);
    inst.fault.kind = FaultKind::LossOfEffectiveness;
    inst.fault.joint_mask = 0b100;
    inst.fault.magnitude = 1.0;
    let (out, _) = run_traced(&study, &inst);
    let k_f = inst.fault.onset_step;
    assert!(out.diverged);
    let k = out.diverged_step.unwrap();
    assert!((k_f + 40..=k_f + 50).contains(&k), "diverged at step {k}, onset {k_f}");
    assert!(out.rms_err_post.iter().all(Option::is_none));
    assert!(out.tau_rms.iter().all(Option::is_none));
    assert!(out.rms_err_pre[3].is_some(), "the pre-fault window finished before divergence");
}

#[test]
fn measurement_noise_has_the_requested_spread() {
    let study = paper();
    let mut inst = study.instance(0);
    inst.noise_sigma = [1e-3, 2e-3, 3e-3];
    let (_, rows) = run_traced(&study, &inst);
    for j in 0..3 {
        let d: Vec<f64> = rows.iter().map(|r| r.qm[j] - r.truth.q[j]).collect();
        let sd = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
        let want = inst.noise_sigma[j];
        assert!((sd / want - 1.0).abs() < 0.1, "joint {j}: {sd} vs {want}");
    }
}
