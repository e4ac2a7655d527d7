//! Stage 3's decision rules, one channel at a time (docs/MODEL.md §7): the
//! run counts of the threshold and classifier rules and the CUSUM sum. The
//! f64 detector, the one-pass evaluator (CUSUM) and the f32 lanes call
//! these; their WGSL twins are in `decide` of shaders/stages/decide.wgsl, each
//! under a comment naming its kernel.

use super::{Float, Mask, one, zero};

/// The threshold rule's run on one channel after a step: one longer where
/// |z| > λ, else 0 (a NaN z breaks the run). The channel fires once the
/// run reaches h.
#[inline(always)]
pub fn threshold_run<F: Float>(run: F, z: F, lambda: F) -> F {
    z.abs().gt(lambda).select(run + one(), zero())
}

/// The classifier rule's run for one class after a step: one longer where
/// the net picked this class, else 0. The class fires once the run reaches h.
#[inline(always)]
pub fn class_run<F: Float>(run: F, picked: F::Mask) -> F {
    picked.select(run + one(), zero())
}

/// The CUSUM sum on one channel after a step: g = max(0, g + |z| − ν) (a
/// NaN sum restarts at 0). The channel fires once g exceeds H.
#[inline(always)]
pub fn cusum_sum<F: Float>(g: F, z: F, drift: F) -> F {
    (g + z.abs() - drift).max(zero())
}

/// Whether a run of h or more has been reached (threshold, classifier).
#[inline(always)]
pub fn run_fires<F: Float>(run: F, h: F) -> F::Mask {
    run.ge(h)
}

/// Whether a CUSUM sum exceeds H.
#[inline(always)]
pub fn cusum_fires<F: Float>(g: F, big_h: F) -> F::Mask {
    g.gt(big_h)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The run of h = 3 over a sequence, against counting by hand.
    #[test]
    fn the_runs_and_the_sum_follow_their_definitions() {
        let z = [6.0, -7.0, 2.0, 5.5, 5.5, -9.0, f64::NAN, 8.0];
        let (mut run, mut g) = (0.0, 0.0);
        let mut fired = Vec::new();
        for (k, &x) in z.iter().enumerate() {
            run = threshold_run(run, x, 5.0);
            g = cusum_sum(g, x, 1.0);
            fired.push((run_fires(run, 3.0), run, g));
            let by_hand = z[..=k].iter().rev().take_while(|v| v.abs() > 5.0).count() as f64;
            assert_eq!(run, by_hand, "step {k}");
        }
        assert_eq!(
            fired.iter().map(|f| f.0).collect::<Vec<_>>(),
            [false, false, false, false, false, true, false, false]
        );
        // g: 5, 11, 12, 16.5, 21, 29, then NaN restarts it, 7.
        assert_eq!(fired.iter().map(|f| f.2).collect::<Vec<_>>(), [5.0, 11.0, 12.0, 16.5, 21.0, 29.0, 0.0, 7.0]);
        assert!(cusum_fires(21.0f64, 20.0) && !cusum_fires(20.0f64, 20.0));
        assert_eq!(class_run(2.0f32, true), 3.0);
        assert_eq!(class_run(2.0f32, false), 0.0);
    }
}
