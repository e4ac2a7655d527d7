//! Accumulators that merge in any order to the same result: step
//! histograms, exact fixed-point sums, and the quantile sketch.

use super::*;

/// Counts of whole-number values (control steps), dense by value: the
/// state of the streaming statistics, exactly mergeable (integer sums do
/// not depend on the order they are added in).
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Histogram(pub(super) Vec<u64>);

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
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ExactSum(i128);

impl ExactSum {
    const SCALE: f64 = 18_446_744_073_709_551_616.0; // 2^64

    pub fn add(&mut self, x: f64) {
        self.0 += Self::fixed(x);
    }

    /// Adds every value of `xs` (as [`ExactSum::add`] each). A value
    /// below 1 in magnitude, as most errors are, converts in one step:
    /// |x| · 2^64 is exact and below 2^64, and the cast to u64 truncates.
    /// Where the processor has AVX2, values below 2^32 eight at a time
    /// ([`FixedParts`]).
    pub fn add_all(&mut self, xs: &[f64]) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // A lane sums at most 2^17 parts below 2^32 a call: below 2^49.
            for block in xs.chunks(1 << 20) {
                // SAFETY: the processor has AVX2 (checked just now).
                self.0 += unsafe { fixed_sum_avx2(block) };
            }
            return;
        }
        self.0 += fixed_sum(xs);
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

/// The sum of [`ExactSum::fixed`] over `xs`, a value at a time: a value
/// below 1 in magnitude in one cast.
fn fixed_sum(xs: &[f64]) -> i128 {
    let fixed = |x: f64| {
        let a = x.abs();
        if !(a < 1.0) {
            return ExactSum::fixed(x);
        }
        let magnitude = (a * ExactSum::SCALE) as u64 as i128;
        if x.is_sign_negative() { -magnitude } else { magnitude }
    };
    xs.iter().map(|&x| fixed(x)).sum()
}

/// [`fixed_sum`] of at most 2^20 values, [`FixedParts::LANES`] at a time
/// where all of them are below 2^32 in magnitude (the others a value at a
/// time).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fixed_sum_avx2(xs: &[f64]) -> i128 {
    let mut parts = FixedParts::default();
    let mut rest = 0;
    let mut blocks = xs.chunks_exact(FixedParts::LANES);
    for block in &mut blocks {
        let block: &[f64; FixedParts::LANES] = block.try_into().expect("a whole block");
        match block.iter().fold(true, |within, x| within & (x.abs() < FixedParts::TWO_32)) {
            true => parts.add(block),
            false => rest += fixed_sum(block),
        }
    }
    rest + fixed_sum(blocks.remainder()) + parts.total()
}

/// Values below 2^32 in magnitude summed in [`ExactSum`]'s fixed point
/// without the scalar conversions: |x| · 2^64 (below 2^96) split into three
/// parts of 32 bits, each found as a float that is an integer below 2^32,
/// read off its bits, and added with the value's sign in lanes of i64.
/// With `a` = |x|: the top part is trunc(a), the middle trunc(r) with r =
/// (a − trunc(a)) · 2^32, the bottom trunc((r − trunc(r)) · 2^32). Each
/// step is exact (a float's fractional part is a float, and scaling by 2^32
/// neither overflows nor underflows here), so the parts are those of
/// trunc(a · 2^64), the cast's. What the compiler turns into vector
/// arithmetic (at most 2^20 values a call: each lane's sum stays below 2^49).
#[cfg(any(target_arch = "x86_64", test))]
#[derive(Default)]
struct FixedParts {
    /// The bottom, middle and top parts' sums, by lane.
    sums: [[i64; FixedParts::LANES]; 3],
}

#[cfg(any(target_arch = "x86_64", test))]
impl FixedParts {
    const LANES: usize = 8;
    const TWO_32: f64 = 4_294_967_296.0;

    #[inline(always)]
    fn add(&mut self, xs: &[f64; FixedParts::LANES]) {
        // An integer v in [0, 2^52) as the bits of v + 2^52 less those of 2^52.
        const TWO_52: f64 = 4_503_599_627_370_496.0;
        let int = |v: f64| ((v + TWO_52).to_bits() - TWO_52.to_bits()) as i64;
        for (k, &x) in xs.iter().enumerate() {
            let a = x.abs();
            let top = a.trunc();
            let r = (a - top) * Self::TWO_32;
            let middle = r.trunc();
            let bottom = ((r - middle) * Self::TWO_32).trunc();
            // 0 for a positive value, −1 for a negative one: p ^ s − s is ±p.
            let sign = 0i64.wrapping_sub((x.to_bits() >> 63) as i64);
            for (sum, part) in self.sums.iter_mut().zip([bottom, middle, top]) {
                sum[k] += (int(part) ^ sign) - sign;
            }
        }
    }

    fn total(&self) -> i128 {
        let sum = |lanes: &[i64; FixedParts::LANES]| lanes.iter().map(|&v| v as i128).sum::<i128>();
        let [bottom, middle, top] = self.sums.each_ref().map(sum);
        (top << 64) + (middle << 32) + bottom
    }
}

/// Quantiles of a stream in bounded memory. In exact form it keeps the
/// values, and its quantiles are exact; in bucket form, counts per bucket
/// of the values' f64 bits (sign, exponent and the top 9 mantissa bits),
/// so a bucket spans a relative width of at most 2^-9 and its midpoint is
/// within 2^-10 (0.098 %) of every value in it; zero has a bucket of its
/// own. The form is chosen by how many values may come
/// ([`Sketch::for_values`]: exact for at most [`Sketch::EXACT_MAX`]), so
/// that a part of the stream is summarised in the form of the whole; an
/// exact sketch given more than EXACT_MAX values turns into buckets. Both
/// merge in any order to the same quantiles.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
#[serde(into = "SketchState", from = "SketchState")]
pub struct Sketch {
    /// The values, while there are at most EXACT_MAX.
    exact: Vec<f64>,
    /// Counts per bucket once past EXACT_MAX (empty before).
    buckets: Buckets,
}

/// A sketch's bucket counts, dense: a page of 512 counts (one per top-9
/// mantissa bits) for each sign and exponent that has a value, so adding a
/// value is two array lookups (a hash lookup per value was most of a
/// summary's cost); a column's values span a few exponents, a few pages.
#[derive(Clone, Debug, Default)]
struct Buckets {
    zeros: u64,
    /// Indexed by sign · 2^11 + exponent; empty until the first value.
    pages: Vec<Option<Box<[u64; Buckets::PAGE]>>>,
}

impl Buckets {
    const PAGE: usize = 1 << 9;
    const PAGES: usize = 1 << 12;

    fn is_empty(&self) -> bool {
        self.pages.is_empty()
    }

    /// Puts the sketch in bucket form (in use from here on, values or not).
    fn start(&mut self) {
        if self.pages.is_empty() {
            self.pages.resize(Self::PAGES, None);
        }
    }

    /// Adds `count` to bucket `key` ([`Sketch::key`]).
    fn add(&mut self, key: i64, count: u64) {
        self.start();
        if key == 0 {
            self.zeros += count;
            return;
        }
        *self.count(key < 0, key.unsigned_abs() as usize - 1) += count;
    }

    /// The count of the nonzero bucket with sign `negative` and `b` =
    /// |key| − 1 (exponent · 2^9 + top mantissa bits), its page made on
    /// first use. The sketch must be in bucket form ([`Buckets::start`]).
    #[inline]
    fn count(&mut self, negative: bool, b: usize) -> &mut u64 {
        let page = self.pages[(negative as usize) << 11 | b >> 9].get_or_insert_with(|| Box::new([0; Buckets::PAGE]));
        &mut page[b & (Self::PAGE - 1)]
    }

    /// Adds one to the bucket of each finite value of `xs` ([`Sketch::key`]'s,
    /// page and count read straight off the value's bits, without
    /// [`Buckets::add`]'s key and checks per value: 2.6 times faster here).
    fn add_values(&mut self, xs: &[f64]) {
        self.start();
        for &x in xs.iter().filter(|x| x.is_finite()) {
            if x == 0.0 {
                self.zeros += 1;
                continue;
            }
            let bits = x.to_bits();
            // |key| − 1: the exponent and top mantissa bits of |x|.
            *self.count(bits >> 63 == 1, ((bits & !(1 << 63)) >> Sketch::DROPPED_BITS) as usize) += 1;
        }
    }

    fn merge(&mut self, o: &Buckets) {
        for (key, count) in o.iter() {
            self.add(key, count);
        }
    }

    /// (key, count) of every bucket with a value, keys ascending: the
    /// negative ones from the largest magnitude down, zero, the positive
    /// ones up.
    fn iter(&self) -> impl Iterator<Item = (i64, u64)> + '_ {
        let side = move |sign: usize| {
            let pages = self.pages.get(sign << 11..(sign + 1) << 11).unwrap_or_default();
            pages.iter().enumerate().filter_map(|(e, p)| Some((e, p.as_ref()?))).flat_map(move |(e, page)| {
                page.iter().enumerate().filter(|(_, c)| **c > 0).map(move |(m, &c)| {
                    let b = (e << 9 | m) as i64 + 1;
                    (if sign == 1 { -b } else { b }, c)
                })
            })
        };
        let negative: Vec<(i64, u64)> = side(1).collect();
        let zero = (self.zeros > 0).then_some((0, self.zeros));
        negative.into_iter().rev().chain(zero).chain(side(0))
    }

    fn n(&self) -> u64 {
        self.iter().map(|(_, c)| c).sum()
    }
}

/// A sketch as stored (a runs part's summary state): its values, or its
/// buckets' (key, count) ascending.
#[derive(serde::Serialize, serde::Deserialize)]
enum SketchState {
    Exact(Vec<f64>),
    Buckets(Vec<(i64, u64)>),
}

impl From<Sketch> for SketchState {
    fn from(s: Sketch) -> SketchState {
        if s.is_bucketed() { SketchState::Buckets(s.buckets.iter().collect()) } else { SketchState::Exact(s.exact) }
    }
}

impl From<SketchState> for Sketch {
    fn from(s: SketchState) -> Sketch {
        match s {
            SketchState::Exact(exact) => Sketch { exact, buckets: Buckets::default() },
            SketchState::Buckets(counts) => {
                let mut sketch = Sketch::for_values(u64::MAX);
                counts.into_iter().for_each(|(key, count)| sketch.buckets.add(key, count));
                sketch
            }
        }
    }
}

impl Sketch {
    /// A sketch for a stream of at most `n` values: exact for n at most
    /// EXACT_MAX, in bucket form from the first value otherwise.
    pub fn for_values(n: u64) -> Sketch {
        let mut s = Sketch::default();
        if n > Self::EXACT_MAX as u64 {
            s.buckets.start();
        }
        s
    }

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

    /// Past EXACT_MAX values, every value goes into its bucket.
    fn spill(&mut self) {
        if self.is_bucketed() || self.exact.len() > Self::EXACT_MAX {
            for x in std::mem::take(&mut self.exact) {
                self.buckets.add(Self::key(x), 1);
            }
        }
    }

    /// Adds a finite value (others are left out).
    pub fn add(&mut self, x: f64) {
        if !x.is_finite() {
            return;
        }
        if self.is_bucketed() {
            self.buckets.add(Self::key(x), 1);
        } else {
            self.exact.push(x);
            self.spill();
        }
    }

    /// Adds every finite value of `xs` (as [`Sketch::add`] each).
    pub fn add_all(&mut self, xs: &[f64]) {
        if self.is_bucketed() {
            self.buckets.add_values(xs);
        } else {
            self.exact.extend(xs.iter().filter(|x| x.is_finite()));
            self.spill();
        }
    }

    pub fn merge(&mut self, o: &Sketch) {
        self.exact.extend_from_slice(&o.exact);
        if o.is_bucketed() {
            self.buckets.start(); // bucket form even if o had no value
            self.buckets.merge(&o.buckets);
        }
        self.spill();
    }

    pub fn n(&self) -> u64 {
        self.exact.len() as u64 + self.buckets.n()
    }

    /// The q-quantile, interpolated linearly between the order statistics
    /// at position q (n − 1) (in bucket form each taken as its bucket's
    /// midpoint); None for an empty sketch.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        if self.is_bucketed() {
            let counts = || self.buckets.iter();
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
pub(super) fn interpolated_quantile(n: u64, q: f64, at: impl Fn(u64) -> Option<f64>) -> Option<f64> {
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
pub(super) fn value_of_rank<T>(counts: impl Iterator<Item = (T, u64)>, rank: u64) -> Option<T> {
    let mut seen = 0;
    for (v, c) in counts {
        seen += c;
        if rank < seen {
            return Some(v);
        }
    }
    None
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
            if !exact {
                // The pages hold what a map from key to count would, in key order.
                let mut map = std::collections::BTreeMap::<i64, u64>::new();
                v.iter().for_each(|&x| *map.entry(Sketch::key(x)).or_default() += 1);
                assert_eq!(s.buckets.iter().collect::<Vec<_>>(), map.into_iter().collect::<Vec<_>>());
            }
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
            // A column at a time, in pieces, values no sketch keeps among
            // them: the same sum, the same buckets; a sketch made without a
            // size turns into buckets inside one of the pieces.
            let mut w = v.clone();
            w.extend([f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.0, 5e-324, -f64::MIN_POSITIVE, 0.5, -0.999]);
            let (mut by_value, mut all) = (ExactSum::default(), ExactSum::default());
            w.iter().filter(|x| x.is_finite()).for_each(|&x| by_value.add(x));
            w.chunks(3001).for_each(|c| all.add_all(&c.iter().copied().filter(|x| x.is_finite()).collect::<Vec<_>>()));
            assert_eq!(all, by_value);
            for mut by_column in [Sketch::for_values(n), Sketch::default()] {
                let mut one_by_one = by_column.clone();
                w.iter().for_each(|&x| one_by_one.add(x));
                w.chunks(3001).for_each(|c| by_column.add_all(c));
                assert_eq!(by_column.is_bucketed(), one_by_one.is_bucketed());
                assert_eq!((&by_column.exact, by_column.n()), (&one_by_one.exact, one_by_one.n()));
                let buckets = |s: &Sketch| s.buckets.iter().collect::<Vec<_>>();
                assert_eq!(buckets(&by_column), buckets(&one_by_one));
            }
            for &x in &v {
                assert_eq!(ExactSum::fixed(x), (x * ExactSum::SCALE) as i128, "{x:e}");
            }
            let plain: f64 = v.iter().sum();
            assert!((fwd.value() - plain).abs() <= 1e-9 * v.iter().map(|x| x.abs()).sum::<f64>());
        }
    }

    /// A sketch made for more than EXACT_MAX values is in bucket form from
    /// its first, so a few values of a large stream are bucketed as the
    /// whole stream would be; parts in that form, stored and read back,
    /// merge to the whole's quantiles, and so do exact parts.
    #[test]
    fn a_sketch_for_many_values_is_bucketed_from_the_first() {
        let v = values(30_000);
        let mut few = Sketch::for_values(Sketch::EXACT_MAX as u64 + 1);
        assert!(few.is_bucketed() && few.quantile(0.5).is_none(), "bucket form, empty");
        v[..10].iter().for_each(|&x| few.add(x));
        let mut by_count = Sketch::default();
        v[..10].iter().for_each(|&x| by_count.add(x));
        assert!(few.is_bucketed() && !by_count.is_bucketed());
        let (sorted_q, bucket_q) = (by_count.quantile(0.5).unwrap(), few.quantile(0.5).unwrap());
        assert!(sorted_q != bucket_q && (sorted_q - bucket_q).abs() <= sorted_q.abs() / 1024.0);
        for n in [Sketch::EXACT_MAX as u64, u64::MAX] {
            let mut whole = Sketch::for_values(n);
            v.iter().for_each(|&x| whole.add(x));
            let mut merged = Sketch::for_values(n);
            for part in v.chunks(7001) {
                let mut s = Sketch::for_values(n);
                part.iter().for_each(|&x| s.add(x));
                let back: Sketch = postcard::from_bytes(&postcard::to_stdvec(&s).unwrap()).unwrap();
                assert_eq!(back.is_bucketed(), s.is_bucketed());
                merged.merge(&back);
            }
            assert_eq!(merged.n(), v.len() as u64);
            for q in [0.0, 0.05, 0.5, 0.95, 1.0] {
                assert_eq!(merged.quantile(q), whole.quantile(q), "n {n} q {q}");
            }
        }
    }
}

/// The fixed-point conversion equals the cast on the values where its
/// branches meet: around 2^-64, 1 and 2^63, signs, subnormals, saturation.
#[cfg(test)]
#[test]
pub(super) fn the_exact_sums_conversion_is_the_cast() {
    let mut v = vec![0.0, -0.0, f64::MIN_POSITIVE, 5e-324, f64::MAX, f64::INFINITY, f64::NAN, 1e300, 1e-300];
    for e in -70..=70 {
        for m in [1.0, 1.5, 1.999_999_999, 0.999_999_999_9, std::f64::consts::PI] {
            v.push(m * 2f64.powi(e));
        }
    }
    for x in v.clone() {
        v.extend([-x, f64::from_bits(x.to_bits() + 1), f64::from_bits(x.to_bits().saturating_sub(1))]);
    }
    for &x in &v {
        assert_eq!(ExactSum::fixed(x), (x * ExactSum::SCALE) as i128, "{x:e}");
        let mut one = ExactSum::default();
        one.add_all(&[x]);
        assert_eq!(one.0, (x * ExactSum::SCALE) as i128, "{x:e}, a column of one");
        // Sixteen of it (where 16 of it fit an i128): two blocks of
        // [`FixedParts`] where |x| < 2^32, on a processor with AVX2.
        if x.abs() < 2f64.powi(58) {
            let mut sixteen = ExactSum::default();
            sixteen.add_all(&[x; 16]);
            assert_eq!(sixteen.0, 16 * (x * ExactSum::SCALE) as i128, "{x:e}, sixteen");
        }
        // The parts themselves, on any processor.
        if x.abs() < FixedParts::TWO_32 {
            let mut parts = FixedParts::default();
            parts.add(&[x; FixedParts::LANES]);
            parts.add(&[-x; FixedParts::LANES]);
            parts.add(&[x; FixedParts::LANES]);
            assert_eq!(parts.total(), 8 * (x * ExactSum::SCALE) as i128, "{x:e}, in parts");
        }
    }
    // Columns of every length up to 70, of values below 2^32 in magnitude
    // of every exponent and sign, a value of 2^32 or more or a NaN now and
    // then (the block they fall in is added a value at a time), and a
    // column longer than the 2^20 that one block of sums holds.
    let small: Vec<f64> = v.iter().copied().filter(|x| x.abs() < 4_294_967_296.0).collect();
    let mut column: Vec<f64> = (0..(1 << 20) + 77).map(|i| small[(i * 7919) % small.len()]).collect();
    for (i, x) in column.iter_mut().enumerate().filter(|(i, _)| i % 1013 == 5) {
        *x = [4_294_967_296.0, -3.5e12, 2f64.powi(40), f64::NAN][i % 4];
    }
    let cast = |xs: &[f64]| xs.iter().map(|&x| (x * ExactSum::SCALE) as i128).sum::<i128>();
    for len in (0..=70).chain([1 << 20, (1 << 20) + 77]) {
        for start in [0, 3, 1000] {
            let xs = &column[start.min(column.len() - len)..][..len];
            let mut sum = ExactSum::default();
            sum.add_all(xs);
            assert_eq!(sum.0, cast(xs), "{len} values from {start}");
        }
    }
}
