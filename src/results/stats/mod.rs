//! The statistics the tables, figures and comparisons use: exact binomial
//! and Poisson intervals, quantile intervals, paired tests, the analytic run
//! length of the h-consecutive rule, the binning of fault magnitudes, and
//! confidence sequences that stay valid under repeated looks.
//!
//! One file per family; everything is re-exported here.

mod binomial;
mod chains;
mod paired;
mod poisson;
mod sequential;
mod streaming;
mod survival;

pub use binomial::*;
pub use chains::*;
pub use paired::*;
pub use poisson::*;
pub use sequential::*;
pub use streaming::*;
pub use survival::*;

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
