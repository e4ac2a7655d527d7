//! The confidence sequences (results::stats::sequential) held to a second
//! implementation: confseq (Howard, Ramdas, McAuliffe & Sekhon's C++ library
//! with Python bindings; `scripts/install-confseq.sh`), run on the same
//! cases through `tests/confseq_values.py`.
//!
//! confseq writes each mixture in the (s, v) form of its paper: s the
//! centred sum, v the intrinsic time, the mixing set by an "optimal" v_opt
//! and α_opt. The mapping to our parameterization, written out here:
//! - its mixing variance ρ = v_opt / (2 ln(1/α_opt) + ln(1 + 2 ln(1/α_opt)))
//!   (one-sided mixtures use 2 α_opt), so a ρ of ours is reached with
//!   v_opt = ρ (2 ln(1/α_opt) + ln(1 + 2 ln(1/α_opt)));
//! - normal: s = sum − n μ, v = n σ²; its two-sided boundary is ours;
//! - beta-binomial: for Bernoulli trials at p, range g = p, h = 1 − p,
//!   s = S − n p, v = n p (1 − p), mixing r = ρ − g h; it is the
//!   beta-binomial mixture whose prior on the success probability is
//!   Beta(r / (1 − p), r / p), so it is ours with that prior (Robbins'
//!   Beta(½, ½) at p = ½, r = ¼);
//! - gamma–Poisson: for events of a Poisson process at rate μ over exposure
//!   T, scale c = 1, s = N − μ T, v = μ T; its prior on the rate is
//!   Gamma(shape ρ, rate ρ/μ) cut to rates above μ (one-sided), so its log
//!   mixture is ours with that prior plus ln Q(N + ρ, μT + ρ) − ln Q(ρ, ρ),
//!   Q the regularized upper incomplete gamma (ours, Gamma(½, 1), at μ = ½).
//!
//! Where confseq is not installed the test says so and passes, unless
//! SCARA_MC_REQUIRE_CONFSEQ is set (as `.ci/run` sets it), where it fails.

use std::io::Write;
use std::process::{Command, Stdio};

use scara_mc::results::stats::{
    BETA_PRIOR, GAMMA_PRIOR, beta_binomial_log_martingale, gamma_poisson_log_martingale, normal_mixture_cs,
    normal_mixture_rho,
};
use serde_json::json;

/// The python that has confseq: SCARA_MC_PYTHON, else the venv
/// `scripts/install-confseq.sh` makes, else `python3`.
fn python() -> Option<String> {
    let candidates = [
        std::env::var("SCARA_MC_PYTHON").ok(),
        Some("/var/tmp/scara-mc-py/bin/python".to_string()),
        Some("python3".to_string()),
    ];
    candidates.into_iter().flatten().find(|py| {
        Command::new(py).args(["-c", "import confseq.boundaries, scipy"]).output().is_ok_and(|o| o.status.success())
    })
}

/// confseq's value for each case (one JSON object each).
fn confseq_values(py: &str, cases: &[serde_json::Value]) -> Vec<f64> {
    let script = crate::repo().join("tests/confseq_values.py");
    let mut child = Command::new(py)
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start the confseq script");
    {
        let mut stdin = child.stdin.take().unwrap();
        for c in cases {
            writeln!(stdin, "{c}").unwrap();
        }
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "the confseq script failed");
    let values: Vec<f64> = String::from_utf8(out.stdout).unwrap().lines().map(|l| l.parse().unwrap()).collect();
    assert_eq!(values.len(), cases.len(), "one value per case");
    values
}

/// confseq's v_opt that gives mixing variance `rho` at `alpha_opt`.
fn v_opt_for(rho: f64, alpha_opt: f64) -> f64 {
    let l = (1.0 / alpha_opt).ln();
    rho * (2.0 * l + (1.0 + 2.0 * l).ln())
}

fn assert_close(ours: f64, theirs: f64, what: &str) {
    let tol = 1e-9 * (1.0 + theirs.abs());
    assert!((ours - theirs).abs() <= tol, "{what}: ours {ours}, confseq {theirs} (difference {})", ours - theirs);
}

fn confseq_or_skip() -> Option<String> {
    let py = python();
    if py.is_none() {
        assert!(
            std::env::var_os("SCARA_MC_REQUIRE_CONFSEQ").is_none(),
            "confseq is required (SCARA_MC_REQUIRE_CONFSEQ) but no python has it: run scripts/install-confseq.sh"
        );
        eprintln!("confseq is not installed (scripts/install-confseq.sh): the cross-check did not run");
    }
    py
}

/// The normal mixture's half-width (ours: √((V + ρ) ln((V + ρ)/(ρ α²))) / n)
/// equals confseq's two-sided boundary / n at the same ρ; and our ρ, the
/// exact minimiser at the planned n, is never wider there than confseq's
/// closed-form approximation of it.
#[test]
fn the_normal_mixture_matches_confseq() {
    let Some(py) = confseq_or_skip() else { return };
    let mut cases = Vec::new();
    let mut ours = Vec::new();
    for (n, range, confidence, planned) in
        [(1u64, 1.0, 0.95, 1000u64), (300, 2.0, 0.95, 1000), (5000, 0.5, 0.99, 200), (12, 3.0, 0.9, 12)]
    {
        let alpha: f64 = 1.0 - confidence;
        let sigma2 = (range / 2.0f64).powi(2);
        let rho = normal_mixture_rho(sigma2 * planned as f64, alpha);
        let (lo, hi) = normal_mixture_cs(0.3 * n as f64, n, range, confidence, planned);
        let v = sigma2 * n as f64;
        cases.push(
            json!({"kind": "normal_bound", "v": v, "alpha": alpha, "v_opt": v_opt_for(rho, alpha), "alpha_opt": alpha}),
        );
        ours.push((hi - lo) / 2.0 * n as f64);
        // confseq's own ρ for the planned n, at the planned n.
        let v0 = sigma2 * planned as f64;
        cases.push(json!({"kind": "normal_bound", "v": v0, "alpha": alpha, "v_opt": v0, "alpha_opt": alpha}));
        let mine_at_planned = normal_mixture_cs(0.0, planned, range, confidence, planned);
        ours.push((mine_at_planned.1 - mine_at_planned.0) / 2.0 * planned as f64);
    }
    let theirs = confseq_values(&py, &cases);
    for (k, (o, t)) in ours.iter().zip(&theirs).enumerate() {
        if k % 2 == 0 {
            assert_close(*o, *t, &format!("normal boundary, case {}", k / 2));
        } else {
            assert!(*o <= *t * (1.0 + 1e-12), "case {}: ours {o} wider than confseq's {t} at the planned n", k / 2);
        }
    }
}

/// The beta-binomial log martingale equals confseq's two-sided beta-binomial
/// log mixture under the mapping above, over successes, trials, p and
/// mixing; and at p = ½ with r = ¼ confseq's is ours with Robbins' prior.
#[test]
fn the_beta_binomial_mixture_matches_confseq() {
    let Some(py) = confseq_or_skip() else { return };
    let alpha_opt: f64 = 0.05;
    let mut cases = Vec::new();
    let mut ours = Vec::new();
    let mut push = |s: u64, n: u64, p: f64, r: f64, prior: (f64, f64)| {
        let (g, h) = (p, 1.0 - p);
        let rho = r + g * h;
        cases.push(json!({
            "kind": "beta_binomial_log", "s": s as f64 - n as f64 * p, "v": n as f64 * g * h,
            "v_opt": v_opt_for(rho, alpha_opt), "g": g, "h": h, "alpha_opt": alpha_opt,
        }));
        ours.push(beta_binomial_log_martingale(s, n, p, prior));
    };
    for (s, n) in [(0u64, 10u64), (3, 400), (40, 200), (7, 7), (120, 10_000)] {
        for p in [0.001, 0.02, 0.3, 0.5, 0.9] {
            for r in [0.05, 0.25, 2.0] {
                push(s, n, p, r, (r / (1.0 - p), r / p));
            }
        }
        push(s, n, 0.5, 0.25, BETA_PRIOR);
    }
    let theirs = confseq_values(&py, &cases);
    for (k, (o, t)) in ours.iter().zip(&theirs).enumerate() {
        assert_close(*o, *t, &format!("beta-binomial, case {k}"));
    }
}

/// The gamma–Poisson log martingale equals confseq's one-sided gamma–Poisson
/// log mixture less its truncation, ln Q(N + ρ, μT + ρ) − ln Q(ρ, ρ), over
/// events, exposure, rate and mixing; at μ = ½, ρ = ½ with our prior.
#[test]
fn the_gamma_poisson_mixture_matches_confseq() {
    let Some(py) = confseq_or_skip() else { return };
    let alpha_opt: f64 = 0.05;
    let mut cases = Vec::new();
    let mut ours = Vec::new();
    let mut push = |events: u64, t: f64, mu: f64, rho: f64, prior: (f64, f64)| {
        let n = events as f64;
        cases.push(json!({
            "kind": "gamma_poisson_log", "s": n - mu * t, "v": mu * t,
            "v_opt": v_opt_for(rho, 2.0 * alpha_opt), "c": 1.0, "alpha_opt": alpha_opt,
        }));
        cases.push(json!({"kind": "ln_upper_gamma", "a": n + rho, "x": mu * t + rho}));
        cases.push(json!({"kind": "ln_upper_gamma", "a": rho, "x": rho}));
        ours.push(gamma_poisson_log_martingale(events, t, mu, prior));
    };
    for (events, t) in [(0u64, 3.0), (5, 10.0), (120, 60.0), (2, 400.0)] {
        for mu in [0.01, 0.5, 2.0] {
            for rho in [0.1, 0.5, 3.0] {
                push(events, t, mu, rho, (rho, rho / mu));
            }
        }
        push(events, t, 0.5, 0.5, GAMMA_PRIOR);
    }
    let theirs = confseq_values(&py, &cases);
    let mut compared = 0;
    for (k, (o, t)) in ours.iter().zip(theirs.chunks(3)).enumerate() {
        // Far above the events seen, Q(N + ρ, μT + ρ) underflows and
        // confseq's log mixture with it: no value to compare there.
        let untruncated = t[0] - t[1] + t[2];
        if untruncated.is_finite() {
            assert_close(*o, untruncated, &format!("gamma-Poisson, case {k}"));
            compared += 1;
        }
    }
    assert!(compared >= 30, "only {compared} of {} cases had a finite confseq value", ours.len());
}
