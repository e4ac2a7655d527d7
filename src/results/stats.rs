//! The statistics the tables and figures use: binomial intervals, the
//! analytic run length of the h-consecutive rule, the normal tail, and the
//! binning of fault magnitudes.

/// The 95 % Wilson score interval for x successes in n trials.
pub fn wilson_interval(x: f64, n: f64) -> (f64, f64) {
    if n <= 0.0 {
        return (f64::NAN, f64::NAN);
    }
    let z = 1.959_963_984_540_054;
    let p = x / n;
    let z2n = z * z / n;
    let centre = (p + z2n / 2.0) / (1.0 + z2n);
    let half = z * (p * (1.0 - p) / n + z2n / (4.0 * n)).sqrt() / (1.0 + z2n);
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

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

/// erfc(x) for x ≥ 0 (Numerical Recipes' Chebyshev fit, relative error < 1.2e-7).
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// The analytic expected number of i.i.d. samples up to and including the
/// first run of h consecutive exceedances, each with probability p:
/// (1 − p^h) / ((1 − p) p^h).
pub fn expected_run_length(p: f64, h: u32) -> f64 {
    let ph = p.powi(h as i32);
    (1.0 - ph) / ((1.0 - p) * ph)
}
