//! Confidence sequences: intervals that cover at their level at every look
//! at once, so a study may watch them after each round and stop when they
//! settle its question (optional stopping leaves them valid; a fixed-n
//! interval checked after every round does not cover at its stated level).
//!
//! Each is the set of values whose mixture martingale stays below 1/α,
//! which Ville's inequality makes a (1 − α) sequence: P(∃ n: M_n(θ) ≥ 1/α)
//! ≤ α at the true θ.
//! - a probability: Robbins' beta-binomial mixture (1970), prior
//!   Beta(½, ½) ([`beta_binomial_cs`]);
//! - a rate per unit of exposure (events of a Poisson process): the
//!   gamma–Poisson mixture, prior Gamma(shape ½, rate 1 unit of exposure)
//!   ([`gamma_poisson_cs`]);
//! - the mean of values in a known range: the normal mixture for their
//!   sub-Gaussian sums (Robbins; Howard, Ramdas, McAuliffe & Sekhon 2021),
//!   tuned to be narrowest at a planned n ([`normal_mixture_cs`]).

use statrs::function::gamma::ln_gamma;

/// The beta-binomial mixture's prior Beta(a, b): Jeffreys', whose mass near
/// 0 suits the rare events (false alarms) the studies count.
pub const BETA_PRIOR: (f64, f64) = (0.5, 0.5);

/// The gamma–Poisson mixture's prior: shape ½, rate 1 (one unit of exposure).
pub const GAMMA_PRIOR: (f64, f64) = (0.5, 1.0);

/// ln M_n(p) of the beta-binomial mixture after `s` successes in `n`
/// trials: ln [B(a + s, b + n − s) / B(a, b)] − s ln p − (n − s) ln(1 − p).
pub fn beta_binomial_log_martingale(s: u64, n: u64, p: f64, (a, b): (f64, f64)) -> f64 {
    let (s, f) = (s as f64, (n - s) as f64);
    let ln_beta = |x: f64, y: f64| ln_gamma(x) + ln_gamma(y) - ln_gamma(x + y);
    let ln_lik = if s > 0.0 { s * p.ln() } else { 0.0 } + if f > 0.0 { f * (1.0 - p).ln() } else { 0.0 };
    ln_beta(a + s, b + f) - ln_beta(a, b) - ln_lik
}

/// The (1 − α) = `confidence` beta-binomial confidence sequence for a
/// probability after `s` successes in `n` trials: every p with
/// M_n(p) < 1/α (an interval around s/n; [0, 1] before any trial).
pub fn beta_binomial_cs(s: u64, n: u64, confidence: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let bound = (1.0 / (1.0 - confidence)).ln();
    let m = |p: f64| beta_binomial_log_martingale(s, n, p, BETA_PRIOR);
    let centre = s as f64 / n as f64;
    let lo = if s == 0 { 0.0 } else { crossing(&m, bound, 0.0, centre) };
    let hi = if s == n { 1.0 } else { crossing(&m, bound, centre, 1.0) };
    (lo, hi)
}

/// ln M_t(μ) of the gamma–Poisson mixture after `events` in `exposure`:
/// k ln β − ln Γ(k) + ln Γ(k + N) − (k + N) ln(β + T) − N ln μ + μ T.
pub fn gamma_poisson_log_martingale(events: u64, exposure: f64, mu: f64, (k, beta): (f64, f64)) -> f64 {
    let n = events as f64;
    let ln_lik = if n > 0.0 { n * mu.ln() } else { 0.0 } - mu * exposure;
    k * beta.ln() - ln_gamma(k) + ln_gamma(k + n) - (k + n) * (beta + exposure).ln() - ln_lik
}

/// The (1 − α) gamma–Poisson confidence sequence for a rate after `events`
/// in `exposure` (in the unit the rate is per): every μ with M_t(μ) < 1/α.
pub fn gamma_poisson_cs(events: u64, exposure: f64, confidence: f64) -> (f64, f64) {
    if exposure <= 0.0 {
        return (0.0, f64::INFINITY);
    }
    let bound = (1.0 / (1.0 - confidence)).ln();
    let m = |mu: f64| gamma_poisson_log_martingale(events, exposure, mu, GAMMA_PRIOR);
    let centre = events as f64 / exposure;
    let lo = if events == 0 { 0.0 } else { crossing(&m, bound, 0.0, centre) };
    // M grows as e^{μT} past the centre: double until it is above the bound.
    let mut top = (centre * 2.0).max(1.0 / exposure);
    while m(top) < bound {
        top *= 2.0;
    }
    (lo, crossing(&m, bound, centre, top))
}

/// The (1 − α) normal-mixture confidence sequence for the mean of `n`
/// values summing to `sum`, each within an interval of width `range`
/// (so sub-Gaussian with σ = range/2): |sum − n μ| < √((V + ρ) ln((V + ρ)/(ρ α²)))
/// with V = n σ², its mixing ρ chosen so that it is narrowest at n =
/// `planned`.
pub fn normal_mixture_cs(sum: f64, n: u64, range: f64, confidence: f64, planned: u64) -> (f64, f64) {
    if n == 0 {
        return (f64::NEG_INFINITY, f64::INFINITY);
    }
    let alpha = 1.0 - confidence;
    let sigma2 = (range / 2.0).powi(2);
    let rho = normal_mixture_rho(sigma2 * planned.max(1) as f64, alpha);
    let v = sigma2 * n as f64;
    let half = ((v + rho) * ((v + rho) / (rho * alpha * alpha)).ln()).sqrt() / n as f64;
    let mean = sum / n as f64;
    (mean - half, mean + half)
}

/// The ρ that makes the normal mixture's boundary narrowest at variance
/// `v0`: ρ = v0/(x − 1) with x − ln x = 1 + 2 ln(1/α) (setting the
/// boundary's derivative in ρ to zero), x > 1 found by bisection.
pub fn normal_mixture_rho(v0: f64, alpha: f64) -> f64 {
    let target = 1.0 + 2.0 * (1.0 / alpha).ln();
    let x = crossing(&|x: f64| x - x.ln(), target, 1.0, 2.0 * target + 2.0);
    v0 / (x - 1.0)
}

/// The least scale m ≥ 1 of a sample's counts (every count times m, the
/// estimates held) at which `ok` holds (it holds from some m on), so how
/// much more sampling settles a decision: doubled from 2 until it does
/// (None past `most`), then `halvings` bisection steps.
pub fn least_scale(ok: impl Fn(f64) -> bool, most: f64, halvings: u32) -> Option<f64> {
    let mut hi = 2.0;
    while !ok(hi) {
        hi *= 2.0;
        if hi > most {
            return None;
        }
    }
    let mut lo = 1.0;
    for _ in 0..halvings {
        let mid = 0.5 * (lo + hi);
        if ok(mid) { hi = mid } else { lo = mid }
    }
    Some(hi)
}

/// The point in [a, b] where `f` crosses `level`, by bisection: `f` is
/// monotone there, one side below the level and the other above.
fn crossing(f: &dyn Fn(f64) -> f64, level: f64, a: f64, b: f64) -> f64 {
    let (mut lo, mut hi) = (a, b);
    let rising = f(b) > f(a);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if (f(mid) < level) == rising {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}
