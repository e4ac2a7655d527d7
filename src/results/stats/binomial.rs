//! Binomial statistics: Clopper–Pearson and Wilson intervals, Newcombe's
//! difference, exact tests (McNemar, two-sided binomial), the regularised
//! incomplete beta, and order-statistic intervals for quantiles.

/// The exact two-sided McNemar p-value for `b` pairs that went one way and
/// `c` the other: a binomial test of b against Bin(b + c, ½).
pub fn mcnemar_exact(b: u64, c: u64) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    let k = b.min(c);
    // P(X = i) = C(n, i) / 2^n, C(n, i) built up in logs term by term.
    let (mut ln_choose, mut tail) = (0.0_f64, 0.0);
    let ln_2n = n as f64 * 0.5f64.ln();
    for i in 0..=k {
        if i > 0 {
            ln_choose += ((n - i + 1) as f64 / i as f64).ln();
        }
        tail += (ln_choose + ln_2n).exp();
    }
    (2.0 * tail).min(1.0)
}

/// The Clopper–Pearson ("exact") interval at `confidence` for x successes
/// in n trials: the beta quantiles B(α/2; x, n − x + 1) and
/// B(1 − α/2; x + 1, n − x). NaN for n = 0.
pub fn clopper_pearson(x: f64, n: f64, confidence: f64) -> (f64, f64) {
    use statrs::distribution::{Beta, ContinuousCDF};
    if n <= 0.0 {
        return (f64::NAN, f64::NAN);
    }
    let a = 1.0 - confidence;
    let quantile = |p: f64, q: f64, level: f64| {
        if n <= STATRS_BETA_MAX_N {
            Beta::new(p, q).map_or(f64::NAN, |b| b.inverse_cdf(level))
        } else {
            beta_quantile(p, q, level)
        }
    };
    let lo = if x <= 0.0 { 0.0 } else { quantile(x, n - x + 1.0, a / 2.0) };
    let hi = if x >= n { 1.0 } else { quantile(x + 1.0, n - x, 1.0 - a / 2.0) };
    (lo, hi)
}

/// Up to this n [`clopper_pearson`] takes statrs' Beta quantile; above it,
/// where statrs' incomplete beta function (a continued fraction cut at 140
/// terms) no longer converges and its quantile search may not end,
/// [`beta_quantile`].
pub const STATRS_BETA_MAX_N: f64 = 100_000.0;

/// The regularized incomplete beta function I_x(a, b), by its continued
/// fraction (Lentz's method, on the side of x where it converges fast),
/// run until it converges: about √max(a, b) terms, so it holds for the
/// parameters of 10^8 trials, to about 1e-7 there (the log-gamma
/// differences of its prefactor; 1e-12 below 10^4, tested).
pub fn beta_reg(a: f64, b: f64, x: f64) -> f64 {
    use statrs::function::gamma::ln_gamma;
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x < (a + 1.0) / (a + b + 2.0) {
        (ln_front.exp() * beta_fraction(a, b, x) / a).clamp(0.0, 1.0)
    } else {
        (1.0 - ln_front.exp() * beta_fraction(b, a, 1.0 - x) / b).clamp(0.0, 1.0)
    }
}

/// The continued fraction of I_x(a, b) (Numerical Recipes' betacf) to a
/// relative 1e-15, without a cap that stops it short.
pub(super) fn beta_fraction(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=10_000_000u32 {
        let m = m as f64;
        let m2 = 2.0 * m;
        for aa in [m * (b - m) * x / ((qam + m2) * (a + m2)), -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))] {
            d = 1.0 + aa * d;
            if d.abs() < TINY {
                d = TINY;
            }
            c = 1.0 + aa / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            h *= d * c;
        }
        if (d * c - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// The p-quantile of the Beta(a, b) distribution: the x with I_x(a, b) = p,
/// by bisection on [`beta_reg`] to a relative 1e-14 (at most 200 halvings).
pub fn beta_quantile(a: f64, b: f64, p: f64) -> f64 {
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if beta_reg(a, b, mid) < p {
            lo = mid
        } else {
            hi = mid
        }
        if hi - lo <= 1e-14 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// The Wilson score interval at `confidence` for x successes in n (the
/// building block of [`newcombe_difference`]). NaN for n = 0.
pub(super) fn wilson(x: f64, n: f64, confidence: f64) -> (f64, f64) {
    use statrs::distribution::{ContinuousCDF, Normal};
    if n <= 0.0 {
        return (f64::NAN, f64::NAN);
    }
    let z = Normal::standard().inverse_cdf(0.5 + confidence / 2.0);
    let (z2, p) = (z * z, x / n);
    let centre = (x + z2 / 2.0) / (n + z2);
    let half = z / (n + z2) * (n * p * (1.0 - p) + z2 / 4.0).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The interval at `confidence` for p1 − p2 of two independent proportions
/// x1/n1 and x2/n2, Newcombe's hybrid score method (his method 10, from the
/// two Wilson intervals). NaN where either sample is empty.
pub fn newcombe_difference(x1: f64, n1: f64, x2: f64, n2: f64, confidence: f64) -> (f64, f64) {
    if n1 <= 0.0 || n2 <= 0.0 {
        return (f64::NAN, f64::NAN);
    }
    let (p1, p2) = (x1 / n1, x2 / n2);
    let (l1, u1) = wilson(x1, n1, confidence);
    let (l2, u2) = wilson(x2, n2, confidence);
    let d = p1 - p2;
    (d - ((p1 - l1).powi(2) + (u2 - p2).powi(2)).sqrt(), d + ((u1 - p1).powi(2) + (p2 - l2).powi(2)).sqrt())
}

/// The two-sided exact binomial test of x successes in n at success
/// probability p, as `scipy.stats.binomtest(x, n, p).pvalue` computes it:
/// the total probability of the outcomes no more likely than x (with
/// scipy's relative tolerance 1e-7).
pub fn binomial_two_sided_p(x: u64, n: u64, p: f64) -> f64 {
    use statrs::distribution::{Binomial, Discrete};
    if n > SUMMED_MAX_N {
        return binomial_two_sided_p_tails(x, n, p);
    }
    let Ok(b) = Binomial::new(p, n) else { return f64::NAN };
    let small = b.pmf(x) * (1.0 + 1e-7);
    let total: f64 = (0..=n).map(|k| b.pmf(k)).filter(|&q| q <= small).sum();
    total.min(1.0)
}

/// The binomial CDF and survival function from [`beta_reg`] (statrs'
/// cut its continued fraction short for large n).
pub(super) struct BinomialTails {
    n: u64,
    p: f64,
}

impl BinomialTails {
    /// P(B ≤ k) = I_{1−p}(n − k, k + 1).
    fn cdf(&self, k: u64) -> f64 {
        if k >= self.n { 1.0 } else { beta_reg((self.n - k) as f64, (k + 1) as f64, 1.0 - self.p) }
    }

    /// P(B > k) = I_p(k + 1, n − k).
    fn sf(&self, k: u64) -> f64 {
        if k >= self.n { 0.0 } else { beta_reg((k + 1) as f64, (self.n - k) as f64, self.p) }
    }
}

/// [`binomial_two_sided_p`] through the CDF, in O(log n) evaluations.
pub fn binomial_two_sided_p_tails(x: u64, n: u64, p: f64) -> f64 {
    use statrs::distribution::{Binomial, Discrete};
    let Ok(b) = Binomial::new(p, n) else { return f64::NAN };
    let tails = BinomialTails { n, p };
    let small = b.pmf(x) * (1.0 + 1e-7);
    // The pmf rises up to the mode and falls after it: the outcomes no more
    // likely than x are two tails, found by bisection and summed by the CDF.
    let mode = (((n + 1) as f64 * p).floor() as u64).min(n);
    if b.pmf(mode) <= small {
        return 1.0;
    }
    // Largest k ≤ mode and smallest k ≥ mode with pmf(k) ≤ small.
    let left = (b.pmf(0) <= small).then(|| first_where(0, mode, |k| b.pmf(k) > small).expect("pmf(mode) > small") - 1);
    let right = first_where(mode, n, |k| b.pmf(k) <= small);
    let total = left.map_or(0.0, |k| tails.cdf(k)) + right.map_or(0.0, |k| tails.sf(k - 1));
    total.min(1.0)
}

/// Up to this n [`binomial_two_sided_p`] sums the pmf term by term; above
/// it, it sums the two tails through the CDF (tests hold the two together).
pub const SUMMED_MAX_N: u64 = 20_000;

/// The distribution-free interval at `confidence` for the q-quantile of
/// the sample `x`, from its order statistics as `scipy.stats.quantile_test`
/// gives it (two-sided): with B ~ Bin(n, q) and a = (1 − c)/2,
/// [x_(ppf_B(a) − 1), x_(isf_B(a))] (0-based, sorted); an end is None where
/// the sample is too small for it.
pub fn quantile_interval(x: &[f64], q: f64, confidence: f64) -> (Option<f64>, Option<f64>) {
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    let (lo, hi) = quantile_interval_ranks(s.len() as u64, q, confidence);
    (lo.map(|i| s[i as usize]), hi.map(|i| s[i as usize]))
}

/// The ranks (0-based, in the sorted sample of n) of the ends of
/// [`quantile_interval`]: ppf_B(a) − 1 and isf_B(a) for B ~ Bin(n, q),
/// a = (1 − c)/2; an end is None where the sample is too small for it.
pub fn quantile_interval_ranks(n: u64, q: f64, confidence: f64) -> (Option<u64>, Option<u64>) {
    if n == 0 {
        return (None, None);
    }
    let a = (1.0 - confidence) / 2.0;
    let (ppf, isf) =
        if n <= RECURSION_MAX_N { binomial_ppf_isf_recursion(n, q, a) } else { binomial_ppf_isf_beta(n, q, a) };
    (ppf.checked_sub(1), (isf < n).then_some(isf))
}

/// Up to this n the binomial CDF of [`quantile_interval_ranks`] is summed
/// term by term (O(n)); above it, it comes from the regularized incomplete
/// beta function and a bisection (O(log n) evaluations), so that a sample
/// of 10^7 delays costs microseconds. Tests hold both to the same ranks.
pub const RECURSION_MAX_N: u64 = 10_000;

/// (ppf_B(a), isf_B(a)) from the binomial CDF k = 0 … n, the pmf recursion in logs.
pub fn binomial_ppf_isf_recursion(n: u64, q: f64, a: f64) -> (u64, u64) {
    let (ln_q, ln_1q) = (q.ln(), (1.0 - q).ln());
    let mut ln_pmf = n as f64 * ln_1q;
    let mut acc = 0.0;
    let (mut ppf, mut isf) = (None, None);
    for k in 0..=n {
        acc += ln_pmf.exp();
        let c: f64 = acc.min(1.0);
        if ppf.is_none() && c >= a {
            ppf = Some(k);
        }
        if 1.0 - c <= a {
            isf = Some(k);
            break;
        }
        if k < n {
            ln_pmf += ((n - k) as f64 / (k + 1) as f64).ln() + ln_q - ln_1q;
        }
    }
    (ppf.unwrap_or(n), isf.unwrap_or(n))
}

/// (ppf_B(a), isf_B(a)) by bisection on the binomial CDF and survival
/// function (statrs: the regularized incomplete beta function).
pub fn binomial_ppf_isf_beta(n: u64, q: f64, a: f64) -> (u64, u64) {
    let b = BinomialTails { n, p: q };
    let first = |holds: &dyn Fn(u64) -> bool| first_where(0, n, holds).unwrap_or(n);
    (first(&|k| b.cdf(k).min(1.0) >= a), first(&|k| b.sf(k) <= a))
}

/// The smallest k in lo..=hi for which `holds` (false, then true from some
/// k on), by bisection; None if it holds nowhere there.
pub(super) fn first_where(mut lo: u64, mut hi: u64, holds: impl Fn(u64) -> bool) -> Option<u64> {
    if !holds(hi) {
        return None;
    }
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if holds(mid) { hi = mid } else { lo = mid + 1 }
    }
    Some(lo)
}

#[cfg(test)]
mod large_n_tests {
    use super::*;

    /// P(B ≤ k) for B ~ Bin(n, p) by summing the pmf over the ±40σ window
    /// that holds all of its mass (statrs' pmf, from log-gamma): the
    /// independent check of the incomplete beta function at large n.
    fn summed_cdf(n: u64, p: f64, k: u64) -> f64 {
        use statrs::distribution::{Binomial, Discrete};
        let b = Binomial::new(p, n).unwrap();
        let sd = (n as f64 * p * (1.0 - p)).sqrt();
        let from = (n as f64 * p - 40.0 * sd - 1.0).max(0.0) as u64;
        (from..=k).map(|j| b.pmf(j)).sum()
    }

    #[test]
    fn the_incomplete_beta_function_holds_where_statrs_does_and_beyond() {
        use statrs::function::beta::beta_reg as statrs_beta_reg;
        for (a, b) in [(0.5, 0.5), (2.0, 3.0), (30.0, 7.0), (300.0, 1000.0), (1.0, 5000.0)] {
            for x in [1e-6, 0.01, 0.2, 0.5, 0.77, 0.999] {
                let (mine, theirs) = (beta_reg(a, b, x), statrs_beta_reg(a, b, x));
                assert!(
                    (mine - theirs).abs() <= 1e-12 * theirs.max(1e-300) + 1e-300,
                    "I_{x}({a}, {b}): {mine} vs {theirs}"
                );
            }
        }
        for (n, p) in [(1_000_000u64, 0.3), (10_000_000, 0.02), (100_000_000, 0.5), (100_000_000, 1e-6)] {
            let t = BinomialTails { n, p };
            let sd = (n as f64 * p * (1.0 - p)).sqrt();
            for z in [-3.0, -1.0, 0.0, 2.0] {
                let k = (n as f64 * p + z * sd).max(0.0) as u64;
                let want = summed_cdf(n, p, k);
                // At 10^8 trials the differences of log-gammas near 1.8·10^9
                // leave both forms up to about 1e-7 off (P(B ≤ n/2) = 1/2 +
                // pmf(n/2)/2 = 0.500039894 at p = 1/2: this form 0.500039889,
                // the sum 0.500039902).
                assert!((t.cdf(k) - want).abs() <= 3e-7, "n {n} p {p} k {k}: {} vs {want}", t.cdf(k));
                assert!(
                    (t.cdf(k) + t.sf(k) - 1.0).abs() <= 3e-7,
                    "n {n} p {p} k {k}: cdf + sf = {}",
                    t.cdf(k) + t.sf(k)
                );
            }
        }
    }

    /// Above STATRS_BETA_MAX_N the interval's ends solve their defining
    /// equations, P(B ≥ x | lo) = P(B ≤ x | hi) = 0.025, by the summed pmf.
    #[test]
    fn clopper_pearson_holds_at_10_to_the_8_trials() {
        for (x, n) in [(52_500_000u64, 100_000_000u64), (37u64, 100_000_000), (3_000_000, 10_000_000)] {
            let start = std::time::Instant::now();
            let (lo, hi) = clopper_pearson(x as f64, n as f64, 0.95);
            assert!(start.elapsed().as_secs_f64() < 5.0, "{x}/{n} took {:?}", start.elapsed());
            let phat = x as f64 / n as f64;
            assert!(lo < phat && phat < hi);
            let upper_tail = 1.0 - summed_cdf(n, lo, x - 1);
            let lower_tail = summed_cdf(n, hi, x);
            assert!((upper_tail - 0.025).abs() < 1e-6, "{x}/{n}: P(B >= x | {lo}) = {upper_tail}");
            assert!((lower_tail - 0.025).abs() < 1e-6, "{x}/{n}: P(B <= x | {hi}) = {lower_tail}");
        }
    }
}
