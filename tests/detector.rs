use scara_mc::model::detector::{Detector, DetectorParams, Rule};
use scara_mc::model::rng::normal;
use scara_mc::results::stats::expected_run_length;

/// P(|Z| > λ) for a standard normal Z, by Simpson's rule on the density.
pub fn two_sided_tail(lambda: f64) -> f64 {
    let n = 20_000;
    let h = lambda / n as f64;
    let pdf = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
    let mut s = pdf(0.0) + pdf(lambda);
    for i in 1..n {
        s += pdf(i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    1.0 - 2.0 * s * h / 3.0
}

fn params(rule: Rule, h: u32, lambda: f64) -> DetectorParams {
    DetectorParams { rule, h, arm_step: 1, lambda, cusum_drift: 0.0, cusum_threshold: 1.0, sigma_r: [1.0; 6] }
}

/// Steps to the first alarm when only channel 0 carries i.i.d. N(0, 1).
fn run_length(p: DetectorParams, seed: u64, trial: u32) -> u32 {
    let mut d = Detector::new(p);
    for k in 1.. {
        let r = [normal(seed, trial, k, 0), 0.0, 0.0, 0.0, 0.0, 0.0];
        if let Some(a) = d.update(k, &r, None) {
            assert_eq!(a.joint, 1);
            return k;
        }
    }
    unreachable!()
}

#[test]
fn h_consecutive_rule_matches_the_analytic_expected_run_length() {
    for (h, lambda) in [(1, 2.0), (3, 1.0), (5, 0.5)] {
        let p = two_sided_tail(lambda);
        let expected = expected_run_length(p, h);
        let trials = 20_000;
        let lens: Vec<f64> = (0..trials).map(|i| run_length(params(Rule::Threshold, h, lambda), 5, i) as f64).collect();
        let mean = lens.iter().sum::<f64>() / trials as f64;
        let sd = (lens.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (trials - 1) as f64).sqrt();
        let half = 3.29 * sd / (trials as f64).sqrt(); // 99.9 % interval
        assert!(
            (mean - expected).abs() < half,
            "h = {h}, λ = {lambda}: mean {mean:.3} vs analytic {expected:.3} ± {half:.3}"
        );
    }
}

#[test]
fn the_expected_run_length_formula_has_its_limits() {
    assert!((expected_run_length(0.5, 1) - 2.0).abs() < 1e-12); // geometric: 1/p
    assert!((expected_run_length(0.5, 2) - 6.0).abs() < 1e-12); // classic: two heads in a row
}

#[test]
fn detector_is_silent_before_arming_and_latches_the_first_alarm() {
    let mut p = params(Rule::Threshold, 2, 1.0);
    p.arm_step = 10;
    let mut d = Detector::new(p);
    let big = [5.0, 0.0, 0.0, 0.0, 5.0, 0.0];
    for k in 1..10 {
        assert_eq!(d.update(k, &big, None), None, "step {k} is before t_arm");
    }
    assert_eq!(d.update(10, &big, None), None, "first armed step counts 1");
    let a = d.update(11, &big, None).unwrap();
    // Channels 0 (q1) and 4 (q̇2) reach h together: the lowest index wins.
    assert_eq!((a.step, a.joint), (11, 1));
    assert_eq!(d.update(12, &big, None), None);
    assert_eq!(d.alarm.unwrap().step, 11);
}

#[test]
fn channel_index_names_the_joint_and_a_broken_run_restarts() {
    let mut d = Detector::new(params(Rule::Threshold, 3, 1.0));
    let on = [0.0, 0.0, 0.0, 0.0, 0.0, 2.0]; // q̇3 → joint 3
    let off = [0.0; 6];
    assert_eq!(d.update(1, &on, None), None);
    assert_eq!(d.update(2, &on, None), None);
    assert_eq!(d.update(3, &off, None), None);
    assert_eq!(d.update(4, &on, None), None);
    assert_eq!(d.update(5, &on, None), None);
    let a = d.update(6, &on, None).unwrap();
    assert_eq!((a.step, a.joint), (6, 3));
}

#[test]
fn cusum_accumulates_the_excess_over_its_drift() {
    let mut p = params(Rule::Cusum, 1, 1.0);
    p.cusum_drift = 0.5;
    p.cusum_threshold = 2.0;
    let mut d = Detector::new(p);
    // |z| = 1.5: g grows by 1 a step, passes 2 at the third step.
    let r = [0.0, -1.5, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(d.update(1, &r, None), None);
    assert_eq!(d.update(2, &r, None), None);
    let a = d.update(3, &r, None).unwrap();
    assert_eq!((a.step, a.joint), (3, 2));
}
