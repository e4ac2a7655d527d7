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
    let n = d.len();
    if n < 2 {
        return None;
    }
    let mean = d.iter().sum::<f64>() / n as f64;
    let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    t_interval(n as u64, mean, var, confidence)
}

/// The two-sided t interval at `confidence` of a mean from n values with
/// sample variance `var`, and the t test of mean 0 ([`paired_t`]'s arithmetic
/// once the mean and variance are known). None below two values.
pub fn t_interval(n: u64, mean: f64, var: f64, confidence: f64) -> Option<PairedT> {
    if n < 2 {
        return None;
    }
    let se = (var / n as f64).sqrt();
    let nu = (n - 1) as f64;
    let q = t_quantile(nu, 0.5 + confidence / 2.0)?;
    if !(se > 0.0) {
        // Every difference equal: no spread, no test (scipy gives NaN).
        return Some(PairedT { mean, lo: mean, hi: mean, t: f64::NAN, p: f64::NAN });
    }
    let stat = mean / se;
    Some(PairedT { mean, lo: mean - q * se, hi: mean + q * se, t: stat, p: 2.0 * t_sf(nu, stat.abs())? })
}

/// Above this many degrees of freedom the t distribution's quantile and
/// tail come from expansions in 1/ν: statrs' come from an incomplete beta
/// function that drifts as ν grows (its 0.975 quantile is 3.5e-6 low at
/// ν = 10^5) and whose search did not end at 10^7.
pub const STATRS_T_MAX_DF: f64 = 10_000.0;

/// The p-quantile of Student's t with ν degrees of freedom: statrs' up to
/// [`STATRS_T_MAX_DF`], [`t_quantile_expansion`] above.
pub fn t_quantile(nu: f64, p: f64) -> Option<f64> {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    if nu <= STATRS_T_MAX_DF {
        return Some(StudentsT::new(0.0, 1.0, nu).ok()?.inverse_cdf(p));
    }
    Some(t_quantile_expansion(nu, p))
}

/// The Cornish–Fisher expansion of the t quantile in 1/ν to the fourth
/// order (Hill 1970; its error is of order ν^-5).
fn t_quantile_expansion(nu: f64, p: f64) -> f64 {
    use statrs::distribution::{ContinuousCDF, Normal};
    let z = Normal::standard().inverse_cdf(p);
    let z2 = z * z;
    let g1 = (z2 + 1.0) * z / 4.0;
    let g2 = ((5.0 * z2 + 16.0) * z2 + 3.0) * z / 96.0;
    let g3 = (((3.0 * z2 + 19.0) * z2 + 17.0) * z2 - 15.0) * z / 384.0;
    let g4 = ((((79.0 * z2 + 776.0) * z2 + 1482.0) * z2 - 1920.0) * z2 - 945.0) * z / 92160.0;
    z + (g1 + (g2 + (g3 + g4 / nu) / nu) / nu) / nu
}

/// P(T > t) for Student's t with ν degrees of freedom: statrs' up to
/// [`STATRS_T_MAX_DF`], [`t_sf_expansion`] above.
pub fn t_sf(nu: f64, t: f64) -> Option<f64> {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    if nu <= STATRS_T_MAX_DF {
        return Some(StudentsT::new(0.0, 1.0, nu).ok()?.sf(t));
    }
    Some(t_sf_expansion(nu, t))
}

/// The normal tail at z = t (1 − 1/(4ν)) / √(1 + t²/(2ν)) (Abramowitz and
/// Stegun 26.7.8), for large ν.
fn t_sf_expansion(nu: f64, t: f64) -> f64 {
    normal_sf(t * (1.0 - 1.0 / (4.0 * nu)) / (1.0 + t * t / (2.0 * nu)).sqrt())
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
fn beta_fraction(a: f64, b: f64, x: f64) -> f64 {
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
struct BinomialTails {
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

/// The Kaplan–Meier median of survival data (time, event: false when
/// censored): the first time at which the product-limit survival falls to
/// 0.5 or below; None if it never does.
pub fn km_median(times: &[f64], events: &[bool]) -> Option<f64> {
    let mut order: Vec<usize> = (0..times.len()).collect();
    order.sort_unstable_by(|&a, &b| times[a].total_cmp(&times[b]));
    // (time, events, runs) at each distinct time, ascending.
    let mut groups: Vec<(f64, f64, f64)> = Vec::new();
    for &i in &order {
        match groups.last_mut() {
            Some(g) if g.0 == times[i] => {
                g.1 += events[i] as u8 as f64;
                g.2 += 1.0;
            }
            _ => groups.push((times[i], events[i] as u8 as f64, 1.0)),
        }
    }
    product_limit_median(times.len() as f64, groups)
}

/// The first time at which the product-limit survival Π (1 − d_j / n_j)
/// falls to 0.5 or below, from the (time, events d_j, runs ending) of each
/// distinct time in ascending order, `n` runs in all; None if it never does.
fn product_limit_median<T>(n: f64, groups: impl IntoIterator<Item = (T, f64, f64)>) -> Option<T> {
    let mut at_risk = n;
    let mut survival = 1.0;
    for (t, deaths, leaving) in groups {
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
fn first_where(mut lo: u64, mut hi: u64, holds: impl Fn(u64) -> bool) -> Option<u64> {
    if !holds(hi) {
        return None;
    }
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if holds(mid) { hi = mid } else { lo = mid + 1 }
    }
    Some(lo)
}

/// Counts of whole-number values (control steps), dense by value: the
/// state of the streaming statistics, exactly mergeable (integer sums do
/// not depend on the order they are added in).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Histogram(Vec<u64>);

impl Histogram {
    pub fn add(&mut self, value: u32, count: u64) {
        let v = value as usize;
        if v >= self.0.len() {
            self.0.resize(v + 1, 0);
        }
        self.0[v] += count;
    }

    pub fn merge(&mut self, other: &Histogram) {
        if other.0.len() > self.0.len() {
            self.0.resize(other.0.len(), 0);
        }
        for (a, b) in self.0.iter_mut().zip(&other.0) {
            *a += b;
        }
    }

    /// (value, count) for every value seen, ascending.
    pub fn iter(&self) -> impl Iterator<Item = (u32, u64)> + '_ {
        self.0.iter().enumerate().filter(|(_, c)| **c > 0).map(|(v, &c)| (v as u32, c))
    }

    pub fn count(&self, value: u32) -> u64 {
        self.0.get(value as usize).copied().unwrap_or(0)
    }

    pub fn n(&self) -> u64 {
        self.0.iter().sum()
    }

    /// Σ value (exact).
    pub fn sum(&self) -> u128 {
        self.iter().map(|(v, c)| v as u128 * c as u128).sum()
    }

    /// Σ value² (exact).
    pub fn sum_sq(&self) -> u128 {
        self.iter().map(|(v, c)| (v as u128).pow(2) * c as u128).sum()
    }

    pub fn max(&self) -> Option<u32> {
        self.iter().last().map(|(v, _)| v)
    }

    /// The value of rank `rank` (0-based) in the sorted sample.
    pub fn value_at(&self, rank: u64) -> Option<u32> {
        value_of_rank(self.iter(), rank)
    }

    /// The mean and the two-sided t interval of the mean at `confidence`
    /// ([`t_interval`]), the variance from exact integer sums.
    pub fn t_interval(&self, confidence: f64) -> Option<PairedT> {
        let (n, s, ss) = (self.n() as u128, self.sum(), self.sum_sq());
        if n < 2 {
            return None;
        }
        // (n Σv² − (Σv)²) / (n (n − 1)), the numerator exact.
        let var = (n * ss - s * s) as f64 / (n as f64 * (n - 1) as f64);
        t_interval(n as u64, s as f64 / n as f64, var, confidence)
    }

    /// The q-quantile, interpolated linearly between order statistics at
    /// position q (n − 1); None for an empty sample.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        interpolated_quantile(self.n(), q, |rank| self.value_at(rank).map(f64::from))
    }

    /// [`quantile_interval`] of the sample.
    pub fn quantile_interval(&self, q: f64, confidence: f64) -> (Option<u32>, Option<u32>) {
        let (lo, hi) = quantile_interval_ranks(self.n(), q, confidence);
        (lo.and_then(|r| self.value_at(r)), hi.and_then(|r| self.value_at(r)))
    }
}

/// A sum of floating-point values kept exactly in fixed point (units of
/// 2^-64, in an i128: sums up to ±9.2·10^18), so that it does not depend on
/// the order the values come in: each value is truncated toward zero to a
/// multiple of 2^-64 (5.4·10^-20) once, and the additions are exact.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ExactSum(i128);

impl ExactSum {
    const SCALE: f64 = 18_446_744_073_709_551_616.0; // 2^64

    pub fn add(&mut self, x: f64) {
        self.0 += Self::fixed(x);
    }

    /// `(x * 2^64) as i128`, read off the value's bits: the mantissa shifted
    /// by the exponent, truncated toward zero. The cast alone is a call into
    /// the compiler's runtime, 1.4 % of a 10^6-instance run's processor time.
    fn fixed(x: f64) -> i128 {
        let bits = x.to_bits();
        let exponent = ((bits >> 52) & 0x7ff) as i32;
        // x·2^64 = mantissa · 2^(exponent − 1075 + 64).
        let shift = exponent - 1011;
        let magnitude = match exponent {
            // Infinities, NaN and values whose shift overflows: the cast's
            // saturation.
            0x7ff => return (x * Self::SCALE) as i128,
            _ if shift > 74 => return (x * Self::SCALE) as i128,
            // Subnormals and values below 2^-64 truncate to zero.
            0 => 0,
            _ if shift <= -53 => 0,
            _ => {
                let mantissa = ((bits & ((1 << 52) - 1)) | (1 << 52)) as i128;
                if shift >= 0 { mantissa << shift } else { mantissa >> -shift }
            }
        };
        if bits >> 63 == 1 { -magnitude } else { magnitude }
    }

    pub fn merge(&mut self, o: ExactSum) {
        self.0 += o.0;
    }

    pub fn value(self) -> f64 {
        self.0 as f64 / Self::SCALE
    }
}

/// Quantiles of a stream in bounded memory. Up to [`Sketch::EXACT_MAX`]
/// values it keeps them, and its quantiles are exact; beyond, counts per
/// bucket of the values' f64 bits (sign, exponent and the top 9 mantissa
/// bits), so a bucket spans a relative width of at most 2^-9 and its
/// midpoint is within 2^-10 (0.098 %) of every value in it; zero has a
/// bucket of its own. Which form holds depends only on how many values
/// there are, and both merge in any order to the same quantiles.
#[derive(Clone, Debug, Default)]
pub struct Sketch {
    /// The values, while there are at most EXACT_MAX.
    exact: Vec<f64>,
    /// Counts per bucket, unordered (a hash lookup per value; sorted only
    /// when a quantile is asked for).
    buckets: rustc_hash::FxHashMap<i64, u64>,
}

impl Sketch {
    /// The most values kept exactly.
    pub const EXACT_MAX: usize = 1 << 16;
    const DROPPED_BITS: u32 = 52 - 9;

    /// The bucket of x (monotone in x): 0 for zero, ±(bits >> 43) + ±1 otherwise.
    fn key(x: f64) -> i64 {
        let b = (x.abs().to_bits() >> Self::DROPPED_BITS) as i64 + 1;
        if x == 0.0 {
            0
        } else if x > 0.0 {
            b
        } else {
            -b
        }
    }

    /// The midpoint of bucket `key`.
    fn midpoint(key: i64) -> f64 {
        if key == 0 {
            return 0.0;
        }
        let bits = (key.unsigned_abs() - 1) << Self::DROPPED_BITS;
        let (lo, hi) = (f64::from_bits(bits), f64::from_bits(bits + (1 << Self::DROPPED_BITS)));
        let m = 0.5 * (lo + hi);
        if key > 0 { m } else { -m }
    }

    /// Whether the values went into buckets.
    pub fn is_bucketed(&self) -> bool {
        !self.buckets.is_empty()
    }

    fn bucket(&mut self, x: f64) {
        *self.buckets.entry(Self::key(x)).or_default() += 1;
    }

    /// Past EXACT_MAX values, every value goes into its bucket.
    fn spill(&mut self) {
        if self.is_bucketed() || self.exact.len() > Self::EXACT_MAX {
            for x in std::mem::take(&mut self.exact) {
                self.bucket(x);
            }
        }
    }

    /// Adds a finite value (others are left out).
    pub fn add(&mut self, x: f64) {
        if !x.is_finite() {
            return;
        }
        if self.is_bucketed() {
            self.bucket(x);
        } else {
            self.exact.push(x);
            self.spill();
        }
    }

    pub fn merge(&mut self, o: &Sketch) {
        self.exact.extend_from_slice(&o.exact);
        for (&k, &c) in &o.buckets {
            *self.buckets.entry(k).or_default() += c;
        }
        self.spill();
    }

    pub fn n(&self) -> u64 {
        self.exact.len() as u64 + self.buckets.values().sum::<u64>()
    }

    /// The q-quantile, interpolated linearly between the order statistics
    /// at position q (n − 1) (in bucket form each taken as its bucket's
    /// midpoint); None for an empty sketch.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        if self.is_bucketed() {
            let mut sorted: Vec<(i64, u64)> = self.buckets.iter().map(|(&k, &c)| (k, c)).collect();
            sorted.sort_unstable();
            let counts = || sorted.iter().copied();
            return interpolated_quantile(self.n(), q, |rank| value_of_rank(counts(), rank).map(Self::midpoint));
        }
        let mut sorted = self.exact.clone();
        sorted.sort_by(f64::total_cmp);
        interpolated_quantile(self.n(), q, |rank| sorted.get(rank as usize).copied())
    }
}

/// The q-quantile of n ordered values, interpolated linearly between the
/// order statistics at position q (n − 1); `at` gives the value of a rank
/// (0-based). None for n = 0.
fn interpolated_quantile(n: u64, q: f64, at: impl Fn(u64) -> Option<f64>) -> Option<f64> {
    if n == 0 {
        return None;
    }
    let pos = q * (n - 1) as f64;
    let (lo, hi) = (pos.floor() as u64, pos.ceil() as u64);
    let (x_lo, x_hi) = (at(lo)?, at(hi)?);
    Some(x_lo + (x_hi - x_lo) * (pos - lo as f64))
}

/// The value of rank `rank` (0-based) among values given as (value,
/// count) in ascending order.
fn value_of_rank<T>(counts: impl Iterator<Item = (T, u64)>, rank: u64) -> Option<T> {
    let mut seen = 0;
    for (v, c) in counts {
        seen += c;
        if rank < seen {
            return Some(v);
        }
    }
    None
}

/// [`km_median`] of survival times in whole steps: `censored` and `events`
/// count the runs ending at each time without and with an event.
pub fn km_median_counts(censored: &Histogram, events: &Histogram) -> Option<u32> {
    let top = censored.0.len().max(events.0.len()) as u32;
    let groups = (0..top).map(|t| (t, events.count(t) as f64, (events.count(t) + censored.count(t)) as f64));
    product_limit_median((censored.n() + events.n()) as f64, groups)
}

/// [`hazard_split`] of survival times in whole steps, its sums exact (in
/// half steps, τ = half the longest time): (rate before τ, rate after, per
/// step, and the p-value).
pub fn hazard_split_counts(censored: &Histogram, events: &Histogram) -> Option<(f64, f64, f64)> {
    let longest = censored.max().into_iter().chain(events.max()).max()? as u64;
    let (mut e1, mut e2, mut t1, mut t2) = (0u64, 0u64, 0u128, 0u128);
    for (h, event) in [(censored, false), (events, true)] {
        for (t, c) in h.iter() {
            let twice = 2 * t as u64;
            t1 += (twice.min(longest) * c) as u128;
            t2 += (twice.saturating_sub(longest) * c) as u128;
            if event {
                if twice <= longest { e1 += c } else { e2 += c }
            }
        }
    }
    if e1 + e2 == 0 || t1 == 0 || t2 == 0 {
        return None;
    }
    let (t1, t2) = (t1 as f64 / 2.0, t2 as f64 / 2.0);
    Some((e1 as f64 / t1, e2 as f64 / t2, binomial_two_sided_p(e1, e1 + e2, t1 / (t1 + t2))))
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

#[cfg(test)]
mod streaming_tests {
    use super::*;

    /// A sample of whole numbers with ties, and its histogram.
    fn sample(n: usize, seed: u64, top: u32) -> (Vec<u32>, Histogram) {
        let v: Vec<u32> = (0..n as u64)
            .map(|i| (((i + seed).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 33) % top as u64) as u32)
            .collect();
        let mut h = Histogram::default();
        v.iter().for_each(|&x| h.add(x, 1));
        (v, h)
    }

    #[test]
    fn histogram_statistics_equal_those_of_the_sample() {
        for (n, top) in [(1, 5), (2, 5), (7, 3), (50, 40), (301, 1000), (2000, 17)] {
            let (v, h) = sample(n, n as u64, top);
            let f: Vec<f64> = v.iter().map(|&x| x as f64).collect();
            assert_eq!(h.n(), n as u64);
            assert_eq!(h.sum(), v.iter().map(|&x| x as u128).sum::<u128>());
            for q in [0.5, 0.95] {
                let (lo, hi) = quantile_interval(&f, q, 0.95);
                let (hlo, hhi) = h.quantile_interval(q, 0.95);
                assert_eq!((lo, hi), (hlo.map(f64::from), hhi.map(f64::from)), "n {n} q {q}");
                // Linear interpolation at q (n − 1), from the sorted sample.
                let mut s = f.clone();
                s.sort_by(f64::total_cmp);
                let pos = q * (n - 1) as f64;
                let want = s[pos.floor() as usize] + (s[pos.ceil() as usize] - s[pos.floor() as usize]) * pos.fract();
                assert!((h.quantile(q).unwrap() - want).abs() <= 1e-12 * want.abs().max(1.0), "n {n} q {q}");
            }
            match (paired_t(&f, 0.95), h.t_interval(0.95)) {
                (None, None) => assert!(n < 2),
                (Some(a), Some(b)) => {
                    for (x, y) in [(a.mean, b.mean), (a.lo, b.lo), (a.hi, b.hi)] {
                        assert!((x - y).abs() <= 1e-9 * x.abs().max(1.0), "n {n}: {a:?} vs {b:?}");
                    }
                }
                other => panic!("n {n}: {other:?}"),
            }
        }
    }

    #[test]
    fn survival_from_counts_equals_survival_from_times() {
        for (n, top) in [(1, 5), (9, 4), (200, 30), (1000, 500), (3000, 7)] {
            let (v, _) = sample(n, 3 + n as u64, top);
            let (e, _) = sample(n, 11 + n as u64, 3);
            let events: Vec<bool> = e.iter().map(|&x| x == 0).collect();
            let times: Vec<f64> = v.iter().map(|&x| x as f64).collect();
            let (mut censored, mut alarmed) = (Histogram::default(), Histogram::default());
            for (&t, &ev) in v.iter().zip(&events) {
                if ev { alarmed.add(t, 1) } else { censored.add(t, 1) }
            }
            assert_eq!(km_median(&times, &events), km_median_counts(&censored, &alarmed).map(f64::from), "n {n}");
            match (hazard_split(&times, &events), hazard_split_counts(&censored, &alarmed)) {
                (None, None) => {}
                (Some(a), Some(b)) => {
                    for (x, y) in [(a.0, b.0), (a.1, b.1), (a.2, b.2)] {
                        assert!((x - y).abs() <= 1e-9 * x.abs().max(1e-12), "n {n}: {a:?} vs {b:?}");
                    }
                }
                other => panic!("n {n}: {other:?}"),
            }
        }
    }

    /// The two ways of finding the order-statistic ranks agree, and so do
    /// the two ways of summing the binomial test's tails, where both apply.
    #[test]
    fn the_fast_binomial_forms_equal_the_summed_ones() {
        let a = 0.025;
        for n in (1..=400).chain((401..=RECURSION_MAX_N).step_by(97)) {
            for q in [0.5, 0.95] {
                assert_eq!(binomial_ppf_isf_recursion(n, q, a), binomial_ppf_isf_beta(n, q, a), "n {n} q {q}");
            }
        }
        for n in [10u64, 57, 300, 1999, 5000] {
            for p in [0.02, 0.3, 0.5, 0.91] {
                for x in [0, 1, n / 7, n / 3, n / 2, n - 1, n] {
                    let (summed, tails) = (binomial_two_sided_p(x, n, p), binomial_two_sided_p_tails(x, n, p));
                    assert!((summed - tails).abs() <= 1e-9 * summed.max(1e-300), "{x}/{n} at {p}: {summed} vs {tails}");
                }
            }
        }
    }
}

#[cfg(test)]
mod sketch_tests {
    use super::{ExactSum, Sketch};

    /// Values over many decades, both signs, zeros and ties.
    fn values(n: u64) -> Vec<f64> {
        let mut v: Vec<f64> = (0..n)
            .map(|i| {
                let u = ((i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64) / (1u64 << 53) as f64;
                10f64.powf(-9.0 + 12.0 * u) * if i % 11 == 0 { -1.0 } else { 1.0 }
            })
            .collect();
        v.extend([0.0; 50]);
        v.extend([3.25; 500]);
        v
    }

    /// Up to EXACT_MAX values every quantile is the sample's, exactly;
    /// beyond, within 2^-10; halves merged in either order give the same
    /// quantiles as the whole; sums do not depend on order.
    #[test]
    fn the_sketch_and_the_exact_sum_keep_their_bounds() {
        for (n, exact) in [(20_000u64, true), (100_000, false)] {
            let v = values(n);
            let mut s = Sketch::default();
            v.iter().for_each(|&x| s.add(x));
            assert_eq!(s.is_bucketed(), !exact);
            let mut sorted = v.clone();
            sorted.sort_by(f64::total_cmp);
            let (mut a, mut b) = (Sketch::default(), Sketch::default());
            v[..7000].iter().for_each(|&x| a.add(x));
            v[7000..].iter().for_each(|&x| b.add(x));
            let (mut ab, mut ba) = (a.clone(), b.clone());
            ab.merge(&b);
            ba.merge(&a);
            for q in [0.0, 0.01, 0.05, 0.3, 0.5, 0.9, 0.95, 0.99, 1.0] {
                let pos = q * (v.len() - 1) as f64;
                let (lo, hi) = (sorted[pos.floor() as usize], sorted[pos.ceil() as usize]);
                let want = lo + (hi - lo) * pos.fract();
                let got = s.quantile(q).unwrap();
                let bound = if exact { 0.0 } else { lo.abs().max(hi.abs()) / 1024.0 };
                assert!((got - want).abs() <= bound, "n {n} q {q}: {got} vs {want}");
                assert_eq!(ab.quantile(q), s.quantile(q), "n {n} q {q}: merged halves");
                assert_eq!(ba.quantile(q), s.quantile(q), "n {n} q {q}: merged the other way");
            }
            let (mut fwd, mut back) = (ExactSum::default(), ExactSum::default());
            v.iter().for_each(|&x| fwd.add(x));
            v.iter().rev().for_each(|&x| back.add(x));
            assert_eq!(fwd, back, "the sum does not depend on the order");
            for &x in &v {
                assert_eq!(ExactSum::fixed(x), (x * ExactSum::SCALE) as i128, "{x:e}");
            }
            let plain: f64 = v.iter().sum();
            assert!((fwd.value() - plain).abs() <= 1e-9 * v.iter().map(|x| x.abs()).sum::<f64>());
        }
    }
}

/// The fixed-point conversion equals the cast on the values where its
/// branches meet: around 2^-64, 1 and 2^63, signs, subnormals, saturation.
#[cfg(test)]
#[test]
fn the_exact_sums_conversion_is_the_cast() {
    let mut v = vec![0.0, -0.0, f64::MIN_POSITIVE, 5e-324, f64::MAX, f64::INFINITY, f64::NAN, 1e300, 1e-300];
    for e in -70..=70 {
        for m in [1.0, 1.5, 1.999_999_999, 0.999_999_999_9, std::f64::consts::PI] {
            v.push(m * 2f64.powi(e));
        }
    }
    for x in v.clone() {
        v.extend([-x, f64::from_bits(x.to_bits() + 1), f64::from_bits(x.to_bits().saturating_sub(1))]);
    }
    for x in v {
        assert_eq!(ExactSum::fixed(x), (x * ExactSum::SCALE) as i128, "{x:e}");
    }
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

#[cfg(test)]
mod t_tests {
    use super::{t_quantile, t_quantile_expansion, t_sf, t_sf_expansion};

    /// The expansions against statrs where statrs holds (ν up to 10^4, the
    /// switch): quantiles to 1e-8, tails to 1000/ν² relative; beyond, against
    /// the expansion's first term worked by hand and the normal.
    #[test]
    fn the_large_df_forms_agree_with_statrs() {
        use statrs::distribution::{ContinuousCDF, StudentsT};
        for nu in [2_000.0, 10_000.0] {
            let t = StudentsT::new(0.0, 1.0, nu).unwrap();
            for p in [0.6, 0.975, 0.995] {
                let (exact, q) = (t.inverse_cdf(p), t_quantile_expansion(nu, p));
                assert!((q - exact).abs() <= 1e-8 * exact.abs(), "ν {nu} p {p}: {q} vs {exact}");
            }
            for x in [0.5, 1.96, 3.0, 4.5] {
                let (exact, approx) = (t.sf(x), t_sf_expansion(nu, x));
                // The tail's error falls as ν^-2 (9e-5 relative at ν = 2,000, t = 4.5).
                assert!((approx - exact).abs() <= 1e3 / (nu * nu) * exact, "ν {nu} t {x}: {approx} vs {exact}");
            }
        }
        // At ν = 10^5 the first-order term alone: z + (z³ + z)/(4ν) =
        // 1.959964 + (7.5295 + 1.9600)/400000 = 1.9599877.
        assert!((t_quantile(1e5, 0.975).unwrap() - 1.959_987_7).abs() < 1e-7);
        assert!((t_quantile(1e8, 0.975).unwrap() - 1.959_963_985).abs() < 1e-7);
        assert!((t_sf(1e8, 1.959_963_985).unwrap() - 0.025).abs() < 1e-8);
    }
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
