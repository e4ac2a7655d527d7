//! f32 lane vectors for the batched engine, and the polynomial math (sin/cos,
//! exp, tanh, ln) it uses instead of libm so that it vectorizes and so that a
//! shader can run the very same operations.
//!
//! `V` is a fixed array of lanes with element-wise operators; LLVM turns the
//! lane loops into SIMD instructions. No fused multiply-add is used anywhere:
//! every lane sees the same correctly rounded IEEE operations, so results do
//! not depend on the vector width the CPU offers.

use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// Lanes per vector: one AVX-512 register of f32.
pub const LANES: usize = 16;

#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct V(pub [f32; LANES]);

/// A per-lane condition.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(16))]
pub struct M(pub [bool; LANES]);

macro_rules! lanewise {
    ($trait:ident, $f:ident, $op:tt) => {
        impl $trait for V {
            type Output = V;
            #[inline(always)]
            fn $f(self, o: V) -> V {
                let mut r = [0.0; LANES];
                for i in 0..LANES {
                    r[i] = self.0[i] $op o.0[i];
                }
                V(r)
            }
        }
        impl $trait<f32> for V {
            type Output = V;
            #[inline(always)]
            fn $f(self, o: f32) -> V {
                let mut r = [0.0; LANES];
                for i in 0..LANES {
                    r[i] = self.0[i] $op o;
                }
                V(r)
            }
        }
    };
}
lanewise!(Add, add, +);
lanewise!(Sub, sub, -);
lanewise!(Mul, mul, *);
lanewise!(Div, div, /);

impl Neg for V {
    type Output = V;
    #[inline(always)]
    fn neg(self) -> V {
        self.map(|x| -x)
    }
}

impl AddAssign for V {
    #[inline(always)]
    fn add_assign(&mut self, o: V) {
        *self = *self + o;
    }
}
impl SubAssign for V {
    #[inline(always)]
    fn sub_assign(&mut self, o: V) {
        *self = *self - o;
    }
}
impl MulAssign<f32> for V {
    #[inline(always)]
    fn mul_assign(&mut self, o: f32) {
        *self = *self * o;
    }
}

impl V {
    #[inline(always)]
    pub fn splat(x: f32) -> V {
        V([x; LANES])
    }
    #[inline(always)]
    pub fn zero() -> V {
        V([0.0; LANES])
    }
    #[inline(always)]
    pub fn map(self, f: impl Fn(f32) -> f32) -> V {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            r[i] = f(self.0[i]);
        }
        V(r)
    }
    #[inline(always)]
    pub fn zip(self, o: V, f: impl Fn(f32, f32) -> f32) -> V {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            r[i] = f(self.0[i], o.0[i]);
        }
        V(r)
    }
    #[inline(always)]
    pub fn from_fn(f: impl Fn(usize) -> f32) -> V {
        V(std::array::from_fn(f))
    }
    #[inline(always)]
    pub fn abs(self) -> V {
        self.map(f32::abs)
    }
    #[inline(always)]
    pub fn sqrt(self) -> V {
        self.map(f32::sqrt)
    }
    #[inline(always)]
    pub fn max(self, o: V) -> V {
        self.zip(o, |a, b| if a > b { a } else { b })
    }
    #[inline(always)]
    pub fn min(self, o: V) -> V {
        self.zip(o, |a, b| if a < b { a } else { b })
    }
    #[inline(always)]
    pub fn gt(self, o: V) -> M {
        M(std::array::from_fn(|i| self.0[i] > o.0[i]))
    }
    #[inline(always)]
    pub fn ge(self, o: V) -> M {
        M(std::array::from_fn(|i| self.0[i] >= o.0[i]))
    }
    #[inline(always)]
    pub fn lt(self, o: V) -> M {
        M(std::array::from_fn(|i| self.0[i] < o.0[i]))
    }
}

impl crate::model::stages::Float for V {
    type Scalar = f32;
    type Mask = M;
    #[inline(always)]
    fn splat(x: f32) -> V {
        V::splat(x)
    }
    #[inline(always)]
    fn scale(self, c: f32) -> V {
        self * c
    }
    #[inline(always)]
    fn abs(self) -> V {
        V::abs(self)
    }
    #[inline(always)]
    fn max(self, o: V) -> V {
        V::max(self, o)
    }
    #[inline(always)]
    fn clamp(self, lo: V, hi: V) -> V {
        self.max(lo).min(hi)
    }
    #[inline(always)]
    fn gt(self, o: V) -> M {
        V::gt(self, o)
    }
    #[inline(always)]
    fn ge(self, o: V) -> M {
        V::ge(self, o)
    }
}

impl crate::model::stages::Mask<V> for M {
    #[inline(always)]
    fn select(self, a: V, b: V) -> V {
        M::select(self, a, b)
    }
    #[inline(always)]
    fn or(self, o: M) -> M {
        M::or(self, o)
    }
}

impl std::ops::Not for M {
    type Output = M;
    #[inline(always)]
    fn not(self) -> M {
        M(std::array::from_fn(|i| !self.0[i]))
    }
}

impl M {
    #[inline(always)]
    pub fn splat(b: bool) -> M {
        M([b; LANES])
    }
    #[inline(always)]
    pub fn select(self, a: V, b: V) -> V {
        V(std::array::from_fn(|i| if self.0[i] { a.0[i] } else { b.0[i] }))
    }
    #[inline(always)]
    pub fn and(self, o: M) -> M {
        M(std::array::from_fn(|i| self.0[i] & o.0[i]))
    }
    #[inline(always)]
    pub fn or(self, o: M) -> M {
        M(std::array::from_fn(|i| self.0[i] | o.0[i]))
    }
    #[inline(always)]
    pub fn any(self) -> bool {
        self.0.iter().any(|&b| b)
    }
}

// Cephes single-precision coefficients.
const PIO2_1: f32 = 1.570_312_5;
const PIO2_2: f32 = 4.837_513e-4;
const PIO2_3: f32 = 7.549_79e-8;
const TWO_OVER_PI: f32 = std::f32::consts::FRAC_2_PI;

/// sin x and cos x: quadrant reduction in three parts (Cody–Waite), then
/// minimax polynomials on [−π/4, π/4]. About 1 ulp for |x| < 10⁴.
#[inline(always)]
pub fn sin_cos1(x: f32) -> (f32, f32) {
    let j = (x * TWO_OVER_PI).round_ties_even();
    let r = ((x - j * PIO2_1) - j * PIO2_2) - j * PIO2_3;
    let z = r * r;
    let s = r + r * z * (-1.666_665_5e-1 + z * (8.332_161e-3 + z * -1.951_529_6e-4));
    let c = 1.0 - 0.5 * z + z * z * (4.166_664_6e-2 + z * (-1.388_731_6e-3 + z * 2.443_315_7e-5));
    // Quadrant q: (sin, cos) = (s, c), (c, −s), (−s, −c), (−c, s); branch-free
    // so that the lane loops vectorize.
    let q = to_i32(j);
    let swap = q & 1 != 0;
    let (a, b) = if swap { (c, s) } else { (s, c) };
    let sin = f32::from_bits(a.to_bits() ^ (((q & 2) as u32) << 30));
    let cos = f32::from_bits(b.to_bits() ^ ((((q + 1) & 2) as u32) << 30));
    (sin, cos)
}

#[inline(always)]
pub fn sin_cos(x: V) -> (V, V) {
    let mut s = [0.0; LANES];
    let mut c = [0.0; LANES];
    for i in 0..LANES {
        let (a, b) = sin_cos1(x.0[i]);
        s[i] = a;
        c[i] = b;
    }
    (V(s), V(c))
}

/// eˣ for x in [−87, 88]: n = round(x / ln 2), a degree-6 polynomial on the
/// remainder, and 2ⁿ assembled in the exponent bits.
#[inline(always)]
pub fn exp1(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E).round_ties_even();
    let r = (x - n * 0.693_359_4) - n * -2.121_944_4e-4;
    let p = ((((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 5.000_000_1e-1)
        * r)
        * r
        + r
        + 1.0;
    p * f32::from_bits(((to_i32(n) + 127) as u32) << 23)
}

/// `x as i32` (saturating, NaN to 0) in operations that vectorize: LLVM
/// turns the saturating cast into compares and conditional moves lane by
/// lane (x86 has no instruction for it), which took a sixth of the lanes
/// engine's time. Clamped into range and cleared of NaN first, the value
/// converts with the plain truncating instruction.
#[inline(always)]
pub fn to_i32(x: f32) -> i32 {
    // The largest f32 below 2³¹.
    const TOP: f32 = 2_147_483_520.0;
    let c = if x.is_nan() { 0.0 } else { x.clamp(-2_147_483_648.0, TOP) };
    // SAFETY: c is finite and within i32's range.
    let i = unsafe { c.to_int_unchecked::<i32>() };
    if x > TOP { i32::MAX } else { i }
}

/// tanh x: a polynomial below |x| = 0.625, 1 − 2 / (e^{2|x|} + 1) above.
#[inline(always)]
pub fn tanh1(x: f32) -> f32 {
    let a = x.abs();
    let z = x * x;
    let small = ((((-5.704_988_7e-3 * z + 2.063_908_9e-2) * z - 5.373_971_6e-2) * z + 1.333_144_2e-1) * z
        - 3.333_328_2e-1)
        * z
        * x
        + x;
    let big = 1.0 - 2.0 / (exp1(2.0 * a.min(9.0)) + 1.0);
    let big = f32::from_bits(big.to_bits() | (x.to_bits() & 0x8000_0000));
    if a < 0.625 { small } else { big }
}

#[inline(always)]
pub fn tanh(x: V) -> V {
    x.map(tanh1)
}

/// ln x for positive normal x (Cephes logf).
#[inline(always)]
pub fn ln1(x: f32) -> f32 {
    let bits = x.to_bits();
    let e0 = ((bits >> 23) & 0xff) as i32 - 126;
    let m0 = f32::from_bits((bits & 0x807f_ffff) | 0x3f00_0000); // [0.5, 1)
    let low = m0 < std::f32::consts::FRAC_1_SQRT_2;
    let e = if low { e0 - 1 } else { e0 };
    let m = if low { m0 + m0 - 1.0 } else { m0 - 1.0 };
    let z = m * m;
    let p = ((((((((7.037_683_6e-2 * m - 1.151_461e-1) * m + 1.167_699_9e-1) * m - 1.242_014_1e-1) * m
        + 1.424_932_3e-1)
        * m
        - 1.666_805_8e-1)
        * m
        + 2.000_071_4e-1)
        * m
        - 2.499_999_4e-1)
        * m
        + 3.333_333e-1)
        * m
        * z;
    let ef = e as f32;
    let y = p + ef * -2.121_944_4e-4 - 0.5 * z;
    m + y + ef * 0.693_359_4
}

/// Philox4x32-10 on LANES counters at once (lane-wise, so it vectorizes);
/// counter (instance[l], step, channel, 0). Words 0 and 1 of each output.
#[inline(always)]
pub fn philox_lanes(seed: u64, instance: &[u32; LANES], step: u32, channel: u32) -> ([u32; LANES], [u32; LANES]) {
    let mut c0 = *instance;
    let mut c1 = [step; LANES];
    let mut c2 = [channel; LANES];
    let mut c3 = [0u32; LANES];
    let mut k0 = seed as u32;
    let mut k1 = (seed >> 32) as u32;
    for round in 0..10 {
        if round > 0 {
            k0 = k0.wrapping_add(0x9E37_79B9);
            k1 = k1.wrapping_add(0xBB67_AE85);
        }
        for l in 0..LANES {
            // One widening multiply per product (vpmuludq), where the
            // shader without SHADER_INT64 needs four 16-bit ones
            // (`rng::mulhilo32_halves`): the product is exact either way.
            let p0 = 0xD251_1F53u64 * c0[l] as u64;
            let p1 = 0xCD9E_8D57u64 * c2[l] as u64;
            let (hi0, lo0) = ((p0 >> 32) as u32, p0 as u32);
            let (hi1, lo1) = ((p1 >> 32) as u32, p1 as u32);
            let n0 = hi1 ^ c1[l] ^ k0;
            let n2 = hi0 ^ c3[l] ^ k1;
            c0[l] = n0;
            c1[l] = lo1;
            c2[l] = n2;
            c3[l] = lo0;
        }
    }
    (c0, c1)
}

/// Standard normal numbers for LANES instances: Box–Muller's cosine branch
/// on Philox words 0 and 1, u = (x + ½) / 2³², in f32.
#[inline(always)]
pub fn normal_lanes(seed: u64, instance: &[u32; LANES], step: u32, channel: u32) -> V {
    let (w0, w1) = philox_lanes(seed, instance, step, channel);
    let scale = 1.0 / 4_294_967_296.0;
    V::from_fn(|l| {
        let u1 = (w0[l] as f32 + 0.5) * scale;
        let u2 = (w1[l] as f32 + 0.5) * scale;
        let (_, c) = sin_cos1(std::f32::consts::TAU * u2);
        (-2.0 * ln1(u1)).sqrt() * c
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn to_i32_is_the_saturating_cast() {
        let specials = [f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0, 0.5, -0.5, 2_147_483_520.0];
        let mut checked = 0u64;
        let patterns = (0..=u32::MAX).step_by(127).map(f32::from_bits);
        for x in specials.into_iter().chain(patterns).chain([2_147_483_648.0, -2_147_483_648.0, -2_147_483_904.0]) {
            assert_eq!(to_i32(x), x as i32, "{x:e} ({:#010x})", x.to_bits());
            checked += 1;
        }
        assert!(checked > 30_000_000);
    }

    #[test]
    fn polynomial_math_matches_libm() {
        let mut worst = [0.0f64; 5];
        for i in 0..200_000 {
            // Compare at the f32 input itself, so only the function's own error counts.
            let x = (-20.0 + 40.0 * (i as f64 / 200_000.0)) as f32 as f64;
            let (s, c) = sin_cos1(x as f32);
            worst[0] = worst[0].max((s as f64 - x.sin()).abs());
            worst[1] = worst[1].max((c as f64 - x.cos()).abs());
            let t = tanh1(x as f32) as f64;
            worst[2] = worst[2].max((t - x.tanh()).abs());
            let ex = ((x / 4.0).clamp(-80.0, 80.0) as f32) as f64;
            worst[3] = worst[3].max(((exp1(ex as f32) as f64) / ex.exp() - 1.0).abs());
            let u = ((i as f64 + 0.5) / 200_000.0) as f32 as f64;
            worst[4] = worst[4].max((ln1(u as f32) as f64 - u.ln()).abs() / u.ln().abs().max(1.0));
        }
        // sin, cos, tanh: absolute; exp: relative; ln: relative above 1.
        assert!(worst.iter().all(|&w| w < 4e-7), "{worst:?}");
    }
}
