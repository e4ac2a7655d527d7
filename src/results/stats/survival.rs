//! Censored delays: the Kaplan–Meier median and the split of a hazard, from
//! samples or from step histograms.

use super::*;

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
pub(super) fn product_limit_median<T>(n: f64, groups: impl IntoIterator<Item = (T, f64, f64)>) -> Option<T> {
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
