//! Paired comparisons: Student's t interval (statrs, with an expansion past
//! its range), the Wilcoxon signed-rank test, and the normal tail.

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
pub(super) fn t_quantile_expansion(nu: f64, p: f64) -> f64 {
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
pub(super) fn t_sf_expansion(nu: f64, t: f64) -> f64 {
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
pub(super) fn average_ranks(v: &[f64]) -> (Vec<f64>, Vec<u64>) {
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
pub(super) fn signed_rank_tails(n: usize, r: f64) -> (f64, f64) {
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
pub(super) fn sign_flip_p(nz: &[f64], ranks: &[f64], r_plus: f64) -> f64 {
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
