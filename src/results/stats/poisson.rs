//! Rates with exposure: Garwood's interval and the exact interval of a
//! ratio of two Poisson rates.

use super::*;

/// The exact (Garwood) interval at `confidence` for a Poisson rate with x
/// events in `exposure` (any unit of time; the rate is per that unit):
/// χ²(α/2; 2x)/2 and χ²(1 − α/2; 2x + 2)/2, over the exposure. NaN without
/// exposure.
pub fn garwood(x: f64, exposure: f64, confidence: f64) -> (f64, f64) {
    use statrs::distribution::{ContinuousCDF, Gamma};
    if !(exposure > 0.0) {
        return (f64::NAN, f64::NAN);
    }
    let a = 1.0 - confidence;
    // χ²(p; 2k)/2 is the p-quantile of Gamma(shape k, rate 1).
    let q = |k: f64, p: f64| Gamma::new(k, 1.0).map_or(f64::NAN, |g| g.inverse_cdf(p));
    let lo = if x <= 0.0 { 0.0 } else { q(x, a / 2.0) };
    (lo / exposure, q(x + 1.0, 1.0 - a / 2.0) / exposure)
}

/// The exact conditional interval at `confidence` for the ratio ρ = r₁/r₂
/// of two Poisson rates, x₁ events in exposure t₁ and x₂ in t₂: given
/// x₁ + x₂ = n, x₁ ~ Bin(n, π) with π = ρt₁/(ρt₁ + t₂), so the
/// Clopper–Pearson ends (π_lo, π_hi) give ρ = π/(1 − π) · t₂/t₁ (an upper
/// end of ∞ where x₂ = 0). NaN without events or exposure.
pub fn poisson_ratio_interval(x1: f64, t1: f64, x2: f64, t2: f64, confidence: f64) -> (f64, f64) {
    let n = x1 + x2;
    if !(n > 0.0 && t1 > 0.0 && t2 > 0.0) {
        return (f64::NAN, f64::NAN);
    }
    let (lo, hi) = clopper_pearson(x1, n, confidence);
    let ratio = |p: f64| if p >= 1.0 { f64::INFINITY } else { p / (1.0 - p) * t2 / t1 };
    (ratio(lo), ratio(hi))
}

#[cfg(test)]
mod ratio_tests {
    use super::*;

    #[test]
    fn poisson_ratio_interval_inverts_the_conditional_binomial() {
        // At each end the binomial tail of x1 of n at π(ρ) is α/2, the
        // defining property; summed from the pmf, not from the beta quantile.
        let (x1, t1, x2, t2) = (12.0, 3.0, 30.0, 5.0);
        let (lo, hi) = poisson_ratio_interval(x1, t1, x2, t2, 0.95);
        let pi = |rho: f64| rho * t1 / (rho * t1 + t2);
        let ln_fact = |k: u64| (1..=k).map(|i| (i as f64).ln()).sum::<f64>();
        let pmf = |k: u64, p: f64| {
            let ln_c = ln_fact(42) - ln_fact(k) - ln_fact(42 - k);
            (ln_c + k as f64 * p.ln() + (42 - k) as f64 * (1.0 - p).ln()).exp()
        };
        let upper_tail: f64 = (12..=42).map(|k| pmf(k, pi(lo))).sum();
        let lower_tail: f64 = (0..=12).map(|k| pmf(k, pi(hi))).sum();
        assert!((upper_tail - 0.025).abs() < 1e-9, "{upper_tail}");
        assert!((lower_tail - 0.025).abs() < 1e-9, "{lower_tail}");
        let point = (x1 / t1) / (x2 / t2);
        assert!(lo < point && point < hi, "{lo} {point} {hi}");
        assert_eq!(poisson_ratio_interval(3.0, 1.0, 0.0, 1.0, 0.95).1, f64::INFINITY);
        assert!(poisson_ratio_interval(0.0, 1.0, 0.0, 1.0, 0.95).0.is_nan());
    }
}
