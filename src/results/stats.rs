//! The statistics the tables, figures and comparisons use: exact binomial
//! and Poisson intervals, quantile intervals, paired tests, the analytic run
//! length of the h-consecutive rule, and the binning of fault magnitudes.

/// Groups of magnitudes: the distinct values when few, else 8 log bins.
/// Returns (representative magnitude, bin index) per row.
pub fn magnitude_bins(mags: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let d = sorted_distinct(mags.iter().copied());
    if d.len() <= 12 {
        let idx = mags.iter().map(|m| d.iter().position(|x| x == m).unwrap_or(0)).collect();
        return (d, idx);
    }
    let (lo, hi) = (d[0].max(1e-300).log10(), d[d.len() - 1].max(1e-300).log10());
    let n = 8;
    let width = ((hi - lo) / n as f64).max(1e-12);
    let idx: Vec<usize> = mags.iter().map(|m| (((m.max(1e-300).log10() - lo) / width) as usize).min(n - 1)).collect();
    let centres = (0..n).map(|b| 10f64.powf(lo + (b as f64 + 0.5) * width)).collect();
    (centres, idx)
}

/// The finite values of `v`, sorted, without repeats.
pub fn sorted_distinct(v: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut d: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    d.sort_by(f64::total_cmp);
    d.dedup();
    d
}

/// The analytic expected number of i.i.d. samples up to and including the
/// first run of h consecutive exceedances, each with probability p:
/// (1 − p^h) / ((1 − p) p^h).
pub fn expected_run_length(p: f64, h: u32) -> f64 {
    let ph = p.powi(h as i32);
    (1.0 - ph) / ((1.0 - p) * ph)
}

/// The exact probability that the threshold rule alarms within `steps`
/// armed steps on i.i.d. residuals: each of `channels` independent channels
/// exceeds λ with probability p per step, and an alarm is a run of h
/// exceedances on any channel (the Markov chain over the current run length
/// 0 … h − 1, "fired" absorbing).
pub fn iid_false_alarm_prob(p: f64, h: u32, steps: u32, channels: u32) -> f64 {
    let h = h.max(1) as usize;
    let mut run = vec![0.0; h];
    run[0] = 1.0;
    let mut fired = 0.0;
    for _ in 0..steps {
        let mut next = vec![0.0; h];
        for (len, &mass) in run.iter().enumerate() {
            next[0] += mass * (1.0 - p);
            if len + 1 < h { next[len + 1] += mass * p } else { fired += mass * p }
        }
        run = next;
    }
    // 1 − (1 − fired)^channels, without cancellation for small `fired`.
    -(channels as f64 * (-fired).ln_1p()).exp_m1()
}

/// Mean of `d` with its two-sided t interval at `confidence`, the t
/// statistic for mean 0 and its two-sided p-value (as `scipy.stats.ttest_rel`
/// gives them for paired samples with d = b − a). None below two values.
pub fn paired_t(d: &[f64], confidence: f64) -> Option<PairedT> {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    let n = d.len();
    if n < 2 {
        return None;
    }
    let mean = d.iter().sum::<f64>() / n as f64;
    let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let se = (var / n as f64).sqrt();
    let t = StudentsT::new(0.0, 1.0, (n - 1) as f64).ok()?;
    let q = t.inverse_cdf(0.5 + confidence / 2.0);
    if !(se > 0.0) {
        // Every difference equal: no spread, no test (scipy gives NaN).
        return Some(PairedT { mean, lo: mean, hi: mean, t: f64::NAN, p: f64::NAN });
    }
    let stat = mean / se;
    Some(PairedT { mean, lo: mean - q * se, hi: mean + q * se, t: stat, p: 2.0 * t.sf(stat.abs()) })
}

/// What [`paired_t`] returns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairedT {
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    pub t: f64,
    pub p: f64,
}

/// The two-sided p-value of the Wilcoxon signed-rank test on the paired
/// differences `d`, as `scipy.stats.wilcoxon(d)` computes it by default
/// (zero_method "wilcox", no continuity correction, method "auto"): zeros
/// are dropped; above 50 differences the normal approximation with the tie
/// correction; up to 50 without ties or zeros the exact null distribution;
/// up to 13 with ties or zeros the exact permutation (sign-flip)
/// distribution; otherwise the normal approximation. None without a nonzero
/// difference.
pub fn wilcoxon_p(d: &[f64]) -> Option<f64> {
    let nz: Vec<f64> = d.iter().copied().filter(|&x| x != 0.0).collect();
    let n = nz.len();
    if n == 0 {
        return None;
    }
    let (ranks, ties) = average_ranks(&nz.iter().map(|x| x.abs()).collect::<Vec<_>>());
    let r_plus: f64 = nz.iter().zip(&ranks).filter(|(x, _)| **x > 0.0).map(|(_, r)| r).sum();
    let has_ties = ties.iter().any(|&t| t > 1);
    let zeros = d.len() - n;
    if d.len() <= 50 && !has_ties && zeros == 0 {
        let (cdf, sf) = signed_rank_tails(n, r_plus);
        return Some((2.0 * cdf.min(sf)).min(1.0));
    }
    if d.len() <= 13 {
        return Some(sign_flip_p(&nz, &ranks, r_plus));
    }
    let nf = n as f64;
    let mn = nf * (nf + 1.0) * 0.25;
    let tie_correct: f64 = ties.iter().map(|&t| (t * t * t - t) as f64).sum();
    let se = ((nf * (nf + 1.0) * (2.0 * nf + 1.0) - tie_correct / 2.0) / 24.0).sqrt();
    let z = (r_plus - mn) / se;
    Some(2.0 * normal_sf(z.abs()))
}

/// The upper tail of the standard normal, 1 − Φ(x).
pub fn normal_sf(x: f64) -> f64 {
    use statrs::distribution::{ContinuousCDF, Normal};
    Normal::standard().sf(x)
}

/// Average ranks (1-based) of `v`, ties sharing the mean of their ranks,
/// and the sizes of the groups of equal values.
fn average_ranks(v: &[f64]) -> (Vec<f64>, Vec<u64>) {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut ranks = vec![0.0; v.len()];
    let mut ties = Vec::new();
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
            j += 1;
        }
        let r = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            ranks[k] = r;
        }
        ties.push((j - i + 1) as u64);
        i = j + 1;
    }
    (ranks, ties)
}

/// (P(T ≤ ⌈r⌉), P(T ≥ ⌊r⌋)) for the signed-rank statistic T of n distinct
/// ranks under the null: the counts of subsets of {1 … n} by their sum.
fn signed_rank_tails(n: usize, r: f64) -> (f64, f64) {
    let max = n * (n + 1) / 2;
    let mut counts = vec![0.0_f64; max + 1];
    counts[0] = 1.0;
    for k in 1..=n {
        for s in (k..=max).rev() {
            counts[s] += counts[s - k];
        }
    }
    let total = 2f64.powi(n as i32);
    let (lo, hi) = (r.ceil() as usize, r.floor() as usize);
    let cdf = counts[..=lo.min(max)].iter().sum::<f64>() / total;
    let sf = counts[hi.min(max + 1)..].iter().sum::<f64>() / total;
    (cdf, sf)
}

/// The exact sign-flip permutation p-value of r_plus (two-sided, scipy's
/// `permutation_test` comparison with a relative tolerance of 1e-14).
fn sign_flip_p(nz: &[f64], ranks: &[f64], r_plus: f64) -> f64 {
    let n = nz.len();
    let gamma = (1e-14 * r_plus).abs();
    let (mut le, mut ge) = (0u64, 0u64);
    for mask in 0u64..(1 << n) {
        let t: f64 = (0..n).filter(|&i| mask & (1 << i) != 0).map(|i| ranks[i]).sum();
        le += (t <= r_plus + gamma) as u64;
        ge += (t >= r_plus - gamma) as u64;
    }
    let total = (1u64 << n) as f64;
    (2.0 * (le as f64 / total).min(ge as f64 / total)).min(1.0)
}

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
    let lo = if x <= 0.0 { 0.0 } else { Beta::new(x, n - x + 1.0).map_or(f64::NAN, |b| b.inverse_cdf(a / 2.0)) };
    let hi = if x >= n { 1.0 } else { Beta::new(x + 1.0, n - x).map_or(f64::NAN, |b| b.inverse_cdf(1.0 - a / 2.0)) };
    (lo, hi)
}

/// The Wilson score interval at `confidence` for x successes in n (the
/// building block of [`newcombe_difference`]). NaN for n = 0.
fn wilson(x: f64, n: f64, confidence: f64) -> (f64, f64) {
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
    let Ok(b) = Binomial::new(p, n) else { return f64::NAN };
    let d = b.pmf(x);
    let total: f64 = (0..=n).map(|k| b.pmf(k)).filter(|&q| q <= d * (1.0 + 1e-7)).sum();
    total.min(1.0)
}

/// The Kaplan–Meier median of survival data (time, event: false when
/// censored): the first time at which the product-limit survival falls to
/// 0.5 or below; None if it never does.
pub fn km_median(times: &[f64], events: &[bool]) -> Option<f64> {
    // Without an event the survival never falls.
    if !events.iter().any(|&e| e) {
        return None;
    }
    let mut order: Vec<usize> = (0..times.len()).collect();
    order.sort_unstable_by(|&a, &b| times[a].total_cmp(&times[b]));
    let mut at_risk = times.len() as f64;
    let mut survival = 1.0;
    let mut i = 0;
    while i < order.len() {
        let t = times[order[i]];
        let (mut deaths, mut leaving) = (0.0, 0.0);
        while i < order.len() && times[order[i]] == t {
            deaths += events[order[i]] as u8 as f64;
            leaving += 1.0;
            i += 1;
        }
        if deaths > 0.0 {
            survival *= 1.0 - deaths / at_risk;
            if survival <= 0.5 {
                return Some(t);
            }
        }
        at_risk -= leaving;
    }
    None
}

/// A test of a constant false-alarm hazard over the armed time: the
/// exposure is split at half the longest one, τ; with E₁ events in T₁ of
/// exposure before τ and E₂ in T₂ after, a constant hazard makes E₁ given
/// E₁ + E₂ binomial with p = T₁ / (T₁ + T₂). Returns (rate before, rate
/// after, both per unit of `times`, and the two-sided exact p-value); None
/// without events or exposure on both sides.
pub fn hazard_split(times: &[f64], events: &[bool]) -> Option<(f64, f64, f64)> {
    let tau = 0.5 * times.iter().copied().fold(0.0, f64::max);
    let (mut e1, mut t1, mut e2, mut t2) = (0u64, 0.0, 0u64, 0.0);
    for (&t, &e) in times.iter().zip(events) {
        t1 += t.min(tau);
        t2 += (t - tau).max(0.0);
        if e {
            if t <= tau { e1 += 1 } else { e2 += 1 }
        }
    }
    if e1 + e2 == 0 || !(t1 > 0.0 && t2 > 0.0) {
        return None;
    }
    Some((e1 as f64 / t1, e2 as f64 / t2, binomial_two_sided_p(e1, e1 + e2, t1 / (t1 + t2))))
}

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

/// The distribution-free interval at `confidence` for the q-quantile of
/// the sample `x`, from its order statistics as `scipy.stats.quantile_test`
/// gives it (two-sided): with B ~ Bin(n, q) and a = (1 − c)/2,
/// [x_(ppf_B(a) − 1), x_(isf_B(a))] (0-based, sorted); an end is None where
/// the sample is too small for it.
pub fn quantile_interval(x: &[f64], q: f64, confidence: f64) -> (Option<f64>, Option<f64>) {
    let n = x.len();
    if n == 0 {
        return (None, None);
    }
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    let a = (1.0 - confidence) / 2.0;
    // The binomial CDF, k = 0 … n, from the pmf recursion in logs.
    let mut cdf = Vec::with_capacity(n + 1);
    let (ln_q, ln_1q) = (q.ln(), (1.0 - q).ln());
    let mut ln_pmf = n as f64 * ln_1q;
    let mut acc = 0.0;
    for k in 0..=n {
        acc += ln_pmf.exp();
        cdf.push(acc.min(1.0));
        if k < n {
            ln_pmf += ((n - k) as f64 / (k + 1) as f64).ln() + ln_q - ln_1q;
        }
    }
    let ppf = cdf.iter().position(|&c| c >= a).unwrap_or(n);
    let isf = cdf.iter().position(|&c| 1.0 - c <= a).unwrap_or(n);
    let lo = ppf.checked_sub(1).map(|i| s[i]);
    let hi = (isf < n).then(|| s[isf]);
    (lo, hi)
}

#[cfg(test)]
mod survival_tests {
    use super::{binomial_two_sided_p, km_median};

    /// `scipy.stats.binomtest(x, n, p).pvalue` for these cases.
    #[test]
    fn the_binomial_test_matches_scipy() {
        for (x, n, p, want) in [
            (3, 10, 0.5, 0.34375),
            (7, 20, 0.3, 0.6294979666766769),
            (0, 50, 0.1, 0.008373696343230033),
            (40, 100, 0.55, 0.003355997948845983),
            (120, 200, 0.5, 0.005685155996750306),
        ] {
            let got = binomial_two_sided_p(x, n, p);
            assert!((got - want).abs() < 1e-9 * want.max(1e-3), "{x}/{n} at {p}: {got} vs {want}");
        }
    }

    /// By hand: events at 1, 3, 4 and censoring at 2, 5 give S = 0.8,
    /// 0.533, 0.267 at 1, 3, 4: the median is 4.
    #[test]
    fn the_kaplan_meier_median_by_hand() {
        let t = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(km_median(&t, &[true, false, true, true, false]), Some(4.0));
        assert_eq!(km_median(&t, &[false, false, true, false, false]), None);
    }
}

#[cfg(test)]
mod chain_tests {
    use super::iid_false_alarm_prob;

    /// h = 1 is the closed form 1 − (1 − p)^(steps · channels); h = 2 over 3
    /// steps on one channel is the enumeration of the 8 sequences.
    #[test]
    fn the_chain_matches_closed_forms() {
        let (p, n) = (0.01_f64, 200);
        let closed = 1.0 - (1.0 - p).powi(6 * n);
        assert!((iid_false_alarm_prob(p, 1, n as u32, 6) - closed).abs() < 1e-14);
        let q = 0.3;
        // Runs of two in 3 steps: 110, 011, 111.
        let enumerated = q * q * (1.0 - q) + (1.0 - q) * q * q + q * q * q;
        assert!((iid_false_alarm_prob(q, 2, 3, 1) - enumerated).abs() < 1e-15);
    }
}
