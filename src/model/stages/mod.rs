//! The arithmetic every CPU engine runs, written once (docs/ARCHITECTURE.md
//! §3): the decision rules' per-channel updates ([`rule`]), the switch rule
//! ([`switch`]), the TDC law ([`control`]) and the integrator with the mass matrix's solve
//! ([`integrate`]). Each kernel is generic over [`Float`], which the f64
//! reference (`f64`, masks `bool`), the one-pass evaluator (`f32`, `f64`)
//! and the f32 lanes engine (`engine::simd::V`, masks `engine::simd::M`)
//! implement; a kernel does the same IEEE operations in the same order for
//! each, so sharing it changes no simulated bit. The shader's twin of each
//! kernel is marked by a comment naming it in `shaders/stages/`.
//!
//! What stays written per engine, and why: the f32 engine integrates and
//! controls in the deviation form δq = q − q_ref (docs/MODEL.md §12), which
//! the f64 reference has no need of, so each forms the law's inputs
//! itself, and its boundary layer multiplies by 1/φ where the reference
//! divides by φ; the mass matrix is summed term by term in f64 and from
//! constants folded once per instance in f32. The one-pass evaluator watches every
//! (h, λ) at once through window minima, equivalent to the run counts of
//! [`rule::threshold_run`] (held by tests/evaluate.rs).

use std::ops::{Add, Div, Mul, Neg, Sub};

pub mod control;
pub mod integrate;
pub mod rule;
pub mod switch;

/// A value an engine computes in: one f64 or f32, or a vector of f32
/// lanes. Comparisons give a [`Mask`] (a `bool` for one value).
pub trait Float:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self>
{
    /// The number in each lane (f64 or f32).
    type Scalar: Scalar;
    type Mask: Mask<Self>;
    fn splat(x: Self::Scalar) -> Self;
    /// self · c, c the same in every lane.
    fn scale(self, c: Self::Scalar) -> Self;
    fn abs(self) -> Self;
    /// The larger of the two; where `self` is NaN, `o` (as f64::max does
    /// for a NaN first argument and the lanes' max for either).
    fn max(self, o: Self) -> Self;
    /// `self` limited to [lo, hi]: a NaN stays NaN in one value (`clamp`)
    /// and becomes `lo` in the lanes (their max, then min), as each engine
    /// always limited its torque.
    fn clamp(self, lo: Self, hi: Self) -> Self;
    fn gt(self, o: Self) -> Self::Mask;
    fn ge(self, o: Self) -> Self::Mask;
}

/// A per-lane condition.
pub trait Mask<F>: Copy {
    /// `a` where the condition holds, `b` elsewhere.
    fn select(self, a: F, b: F) -> F;
    fn or(self, o: Self) -> Self;
}

/// One f64 or f32: a [`Float`] of one lane.
pub trait Scalar: Float<Scalar = Self, Mask = bool> {
    /// A small constant (0.5, 1, 2, 6, a step count), exact in both widths.
    fn of(x: f32) -> Self;
}

macro_rules! scalar {
    ($t:ty) => {
        impl Float for $t {
            type Scalar = $t;
            type Mask = bool;
            #[inline(always)]
            fn splat(x: $t) -> $t {
                x
            }
            #[inline(always)]
            fn scale(self, c: $t) -> $t {
                self * c
            }
            #[inline(always)]
            fn abs(self) -> $t {
                <$t>::abs(self)
            }
            #[inline(always)]
            fn max(self, o: $t) -> $t {
                <$t>::max(self, o)
            }
            #[inline(always)]
            fn clamp(self, lo: $t, hi: $t) -> $t {
                <$t>::clamp(self, lo, hi)
            }
            #[inline(always)]
            fn gt(self, o: $t) -> bool {
                self > o
            }
            #[inline(always)]
            fn ge(self, o: $t) -> bool {
                self >= o
            }
        }
        impl Scalar for $t {
            #[inline(always)]
            fn of(x: f32) -> $t {
                x as $t
            }
        }
        impl Mask<$t> for bool {
            #[inline(always)]
            fn select(self, a: $t, b: $t) -> $t {
                if self { a } else { b }
            }
            #[inline(always)]
            fn or(self, o: bool) -> bool {
                self | o
            }
        }
    };
}
scalar!(f32);
scalar!(f64);

/// 0 and 1 in every lane.
#[inline(always)]
pub fn zero<F: Float>() -> F {
    F::splat(F::Scalar::of(0.0))
}

#[inline(always)]
pub fn one<F: Float>() -> F {
    F::splat(F::Scalar::of(1.0))
}
