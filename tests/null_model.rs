//! The `iid` null model (docs/MODEL.md §6): with z i.i.d. N(0, 1) the
//! threshold rule's per-episode false-alarm probability has an exact value,
//! computed here from the h-run Markov chain over the armed steps and six
//! independent channels, and every engine must agree with it within its
//! 99 % Clopper–Pearson interval.

use scara_mc::engine::lanes::run_batch as run_batch32;
use scara_mc::engine::reference::run_batch;
use scara_mc::model::instance::Outcome;
use scara_mc::study::Study;

use crate::detector::two_sided_tail;
use crate::repo;

const NULL: &str = r#"
[study]
seed = 314
replicates = 3000
episode = 1.5
[residual]
generator = "iid"
[controller]
switching = "never"
[sweep]
detector.h = [1, 2, 3]
detector.lambda = [2.0, 2.5, 3.5]
"#;

/// The exact probability of at least one run of h exceedances within
/// `steps` steps on any of `channels` independent channels: the chain over
/// the current run length 0 … h−1 with "fired" absorbing.
fn exact_false_alarm_prob(p: f64, h: u32, steps: u32, channels: i32) -> f64 {
    let mut run = vec![0.0; h as usize];
    run[0] = 1.0;
    for _ in 0..steps {
        let mut next = vec![0.0; h as usize];
        for (len, &mass) in run.iter().enumerate() {
            next[0] += mass * (1.0 - p);
            if len + 1 < h as usize {
                next[len + 1] += mass * p;
            }
        }
        run = next;
    }
    let quiet: f64 = run.iter().sum();
    1.0 - quiet.powi(channels)
}

/// P(X ≥ k) for X ~ Binomial(n, p), from ln n! sums.
fn upper_tail(n: u32, k: u32, p: f64) -> f64 {
    let ln_fact: Vec<f64> = std::iter::once(0.0)
        .chain((1..=n).scan(0.0, |acc, i| {
            *acc += (i as f64).ln();
            Some(*acc)
        }))
        .collect();
    let ln_pmf = |i: u32| {
        let (i, m) = (i as usize, n as usize);
        ln_fact[m] - ln_fact[i] - ln_fact[m - i] + i as f64 * p.ln() + (m - i) as f64 * (1.0 - p).ln()
    };
    (k..=n).map(|i| ln_pmf(i).exp()).sum()
}

/// The Clopper–Pearson interval at `confidence` for x successes in n, by
/// bisection on the exact binomial tails: P(X ≥ x | lo) = P(X ≤ x | hi) = (1 − c)/2.
fn clopper_pearson(x: u32, n: u32, confidence: f64) -> (f64, f64) {
    let a = (1.0 - confidence) / 2.0;
    // The p where g (decreasing in p) crosses `level`.
    let root = |g: &dyn Fn(f64) -> f64, level: f64| {
        let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if g(mid) > level { lo = mid } else { hi = mid }
        }
        0.5 * (lo + hi)
    };
    // P(X < x) = 1 − a at the lower bound, P(X ≤ x) = a at the upper.
    let lower = if x == 0 { 0.0 } else { root(&|p| 1.0 - upper_tail(n, x, p), 1.0 - a) };
    let upper = if x == n { 1.0 } else { root(&|p| 1.0 - upper_tail(n, x + 1, p), a) };
    (lower, upper)
}

#[test]
fn clopper_pearson_matches_known_intervals() {
    // Standard tabulated values (e.g. 0 of 10: upper 0.3085; 5 of 10: 0.1871–0.8129).
    let (lo, hi) = clopper_pearson(0, 10, 0.95);
    assert!(lo == 0.0 && (hi - 0.308_5).abs() < 1e-4, "{hi}");
    let (lo, hi) = clopper_pearson(5, 10, 0.95);
    assert!((lo - 0.187_1).abs() < 1e-4 && (hi - 0.812_9).abs() < 1e-4, "{lo} {hi}");
}

fn check(name: &str, study: &Study, outcomes: &[Outcome]) {
    let armed = study.context.steps - 50; // k = 50 … K − 1 (t_arm = 0.5 s)
    let n = study.replicates;
    for cell in 0..study.cells.len() as u32 {
        let runs: Vec<&Outcome> = outcomes.iter().filter(|o| o.cell == cell).collect();
        let x = runs.iter().filter(|o| o.false_alarm).count() as u32;
        let inst = study.instance(cell * n);
        let (h, lambda) = (inst.detector.h, inst.detector.lambda);
        let exact = exact_false_alarm_prob(two_sided_tail(lambda), h, armed, 6);
        let (lo, hi) = clopper_pearson(x, n, 0.99);
        eprintln!("{name}: h = {h}, λ = {lambda}: {x}/{n} false alarms, exact {exact:.4}, 99 % CP [{lo:.4}, {hi:.4}]");
        assert!(lo <= exact && exact <= hi, "{name}: h = {h}, λ = {lambda}: exact {exact} outside [{lo}, {hi}]");
        assert!(runs.iter().all(|o| o.alarm_step.is_none_or(|k| k >= 50)), "nothing before arming");
    }
}

#[test]
fn iid_false_alarm_probability_matches_the_exact_markov_chain() {
    let study = Study::from_text(NULL, "null.toml", &repo().join("studies"), "null").unwrap();
    let instances = study.instances();
    check("f32", &study, &run_batch32(&instances, &study.context, &|_| {}));
    let text = NULL.replace("replicates = 3000", "replicates = 1000");
    let small = Study::from_text(&text, "null.toml", &repo().join("studies"), "null").unwrap();
    check("f64", &small, &run_batch(&small.instances(), &small.context, &|_| {}));
}

/// One pass over the i.i.d. null model: every (h, λ) of the evaluated grid
/// against the exact chain, from the detection table a run writes. Each
/// setting is held to its Clopper–Pearson interval at 99 %, Bonferroni-
/// adjusted over the settings so the test as a whole fails by chance with
/// probability at most 1 %.
pub(crate) const NULL_EVALUATED: &str = r#"
[study]
seed = 2718
replicates = 10000
episode = 1.5
[residual]
generator = "iid"
[controller]
switching = "never"
[evaluate]
h = [1, 2, 3, 4]
lambda = { from = 1.0, to = 4.5, step = 0.1 }
"#;

#[test]
fn one_pass_false_alarm_probabilities_match_the_exact_chain_and_calibrate_recovers_lambda() {
    use scara_mc::results::calibrate::{Target, calibrate};
    use scara_mc::results::table::{f64_column, read_parquet};
    let dir = crate::scratch("null_evaluated");
    let (out, study) = crate::support::run_study_text(&dir, "null_evaluated.toml", NULL_EVALUATED);
    let det = read_parquet(&out.join("detection.parquet")).unwrap();
    let col = |name: &str| f64_column(&det, name).unwrap();
    let (hs, lambdas, xs, ns) = (col("h"), col("lambda"), col("n_false_alarm"), col("n_runs"));
    let armed = study.context.steps - 50;
    let m = det.height();
    assert_eq!(m, 4 * 36);
    let confidence = 1.0 - 0.01 / m as f64;
    for i in 0..m {
        let (h, lambda) = (hs[i].unwrap() as u32, lambdas[i].unwrap());
        let (x, n) = (xs[i].unwrap() as u32, ns[i].unwrap() as u32);
        // (1 − quiet⁶ can round a hair below zero.)
        let exact = exact_false_alarm_prob(two_sided_tail(lambda), h, armed, 6).max(0.0);
        let (lo, hi) = clopper_pearson(x, n, confidence);
        assert!(lo <= exact && exact <= hi, "h = {h}, λ = {lambda}: {x}/{n}, exact {exact} outside [{lo}, {hi}]");
    }
    // calibrate: the smallest grid λ whose exact probability meets the target,
    // give or take the grid step (its bound is an upper confidence bound).
    let target = 0.05;
    let rows = calibrate(&out, &[Target::PerEpisode(target)], 0.95).unwrap();
    assert_eq!(rows.len(), 4);
    for r in &rows {
        let h = r.h.unwrap();
        let grid: Vec<f64> = (0..36).map(|i| 1.0 + 0.1 * i as f64).collect();
        let exact = grid
            .iter()
            .copied()
            .find(|&l| exact_false_alarm_prob(two_sided_tail(l), h, armed, 6) <= target)
            .expect("the grid reaches the target");
        assert!(exact > grid[0], "h = {h}: the target lies inside the grid");
        let star = r.lambda_star.expect("a λ qualifies");
        eprintln!("h = {h}: calibrated λ* = {star}, exact {exact:.1}");
        assert!((star - exact).abs() <= 0.1 + 1e-9, "h = {h}: λ* = {star}, exact {exact}");
    }
    assert!(out.join("calibration.csv").exists());
}

/// Residual consistency on the null model: z is i.i.d. N(0, 1), so per
/// channel the pooled mean of z² is 1 within its sampling error (√(2/N) for
/// N steps) and the lag-1 autocorrelation 0 (1/√N); the f64 and f32 engines
/// give the same per-run columns to f32 rounding.
#[test]
fn residual_consistency_is_one_and_white_on_the_null_model() {
    let text = NULL.replace("replicates = 3000", "replicates = 1000");
    let study = Study::from_text(&text, "null.toml", &repo().join("studies"), "null").unwrap();
    let instances = study.instances();
    let (a, b) = (run_batch(&instances, &study.context, &|_| {}), run_batch32(&instances, &study.context, &|_| {}));
    let armed = study.context.steps - 50;
    for c in 0..6 {
        let (mut n, mut sq, mut lag) = (0.0, 0.0, 0.0);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.z_steps, armed, "every armed step of a fault-free run counts");
            assert_eq!(x.z_steps, y.z_steps);
            let (r, l) = (x.z_rms[c].unwrap(), x.z_lag1[c].unwrap());
            assert!((r - y.z_rms[c].unwrap()).abs() < 1e-5 * r, "rms f64 {r} vs f32 {:?}", y.z_rms[c]);
            assert!((l - y.z_lag1[c].unwrap()).abs() < 1e-4, "lag-1 f64 {l} vs f32 {:?}", y.z_lag1[c]);
            // Common random numbers: every cell sees the same z, so one cell
            // holds all the independent samples.
            if x.cell == 0 {
                n += x.z_steps as f64;
                sq += x.z_steps as f64 * r * r;
                lag += x.z_steps as f64 * l;
            }
        }
        let (ms, lag1) = (sq / n, lag / n);
        assert!((ms - 1.0).abs() < 4.0 * (2.0 / n).sqrt(), "channel {c}: mean z² {ms} over {n} steps");
        // Each run's lag-1 estimate is biased by about −1/steps; allow for it.
        assert!((lag1 + 1.0 / armed as f64).abs() < 4.0 / n.sqrt() + 1.0 / armed as f64, "channel {c}: lag-1 {lag1}");
    }
}
