//! One-pass detector evaluation (docs/MODEL.md §7): every evaluated setting
//! (h, λ, or the CUSUM threshold H) watches the same residual sequence, and
//! its first alarm is the one a separate run with that setting would raise.
//!
//! Until its first alarm a run's trajectory does not depend on its detector
//! setting, so this is exact on runs that do not switch on the detector. The
//! cost per step is small against the RK4: per channel a sliding minimum of
//! |z| over the last h steps (threshold), one CUSUM sum (CUSUM) or one run
//! length per class (classifier), compared against the sorted grid. Along a
//! sorted grid the alarmed settings of one h are always a prefix (a higher λ
//! or H, or a longer h, alarms no earlier), so each step only looks at the
//! first not yet alarmed.

use crate::Real;
use crate::model::detector::{Alarm, Rule, channel_joint};
use crate::model::stages::Float;
use crate::model::stages::rule::cusum_sum;

/// The settings a study evaluates on every instance, each list ascending and
/// without repeats. Which lists apply depends on the instance's rule:
/// threshold: every (h, λ); classifier: every h; CUSUM: every H.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalGrid {
    pub h: Vec<u32>,
    pub lambda: Vec<Real>,
    pub cusum_threshold: Vec<Real>,
}

/// What a calibrated detector's false alarms must stay under.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Target {
    /// False alarms per hour of armed fault-free operation.
    PerHour(Real),
    /// Probability of a false alarm per episode.
    PerEpisode(Real),
}

impl Target {
    /// The targets a study with `[evaluate]` calibrates for unless it says.
    pub const DEFAULT: [Target; 3] = [Target::PerHour(1.0), Target::PerHour(10.0), Target::PerHour(100.0)];

    pub fn value(self) -> Real {
        match self {
            Target::PerHour(r) | Target::PerEpisode(r) => r,
        }
    }

    /// A positive finite rate, or a probability in (0, 1).
    pub fn check(self) -> Result<(), String> {
        let v = self.value();
        if !(v > 0.0 && v.is_finite()) || matches!(self, Target::PerEpisode(p) if p >= 1.0) {
            return Err(format!("a target must be a positive rate (or a probability below 1), got {v}"));
        }
        Ok(())
    }
}

impl std::fmt::Display for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Target::PerHour(r) => write!(f, "{r} false alarms per hour"),
            Target::PerEpisode(p) => write!(f, "a false-alarm probability of {p} per episode"),
        }
    }
}

/// One evaluated setting; the fields its rule does not use are None.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Setting {
    pub h: Option<u32>,
    pub lambda: Option<Real>,
    pub cusum_threshold: Option<Real>,
}

impl EvalGrid {
    /// How many settings an instance with `rule` evaluates.
    pub fn len(&self, rule: Rule) -> usize {
        match rule {
            Rule::Threshold => self.h.len() * self.lambda.len(),
            Rule::Classifier => self.h.len(),
            Rule::Cusum => self.cusum_threshold.len(),
        }
    }

    /// Setting `i` of `rule`: threshold settings are h-major (λ varies fastest).
    pub fn setting(&self, rule: Rule, i: usize) -> Setting {
        match rule {
            Rule::Threshold => {
                let nl = self.lambda.len();
                Setting { h: Some(self.h[i / nl]), lambda: Some(self.lambda[i % nl]), cusum_threshold: None }
            }
            Rule::Classifier => Setting { h: Some(self.h[i]), lambda: None, cusum_threshold: None },
            Rule::Cusum => Setting { h: None, lambda: None, cusum_threshold: Some(self.cusum_threshold[i]) },
        }
    }

    /// The longest evaluated h (the sliding window's length).
    pub fn h_max(&self) -> u32 {
        self.h.iter().copied().max().unwrap_or(1)
    }
}

/// The first alarm of one setting: the step and the channel that fired
/// (0..6 in the order q1, q2, q3, q̇1, q̇2, q̇3 for threshold and CUSUM; the
/// class 1..=3 for the classifier); `step == NONE` when it never fired.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EvalAlarm {
    pub step: u32,
    pub channel: u8,
}

impl EvalAlarm {
    pub const NONE: u32 = u32::MAX;
    pub const QUIET: EvalAlarm = EvalAlarm { step: Self::NONE, channel: 0 };

    pub fn get(self) -> Option<(u32, u8)> {
        (self.step != Self::NONE).then_some((self.step, self.channel))
    }

    /// The alarm as the model states it, with the joint its channel names
    /// under `rule` (the class itself for the classifier).
    pub fn alarm(self, rule: Rule) -> Option<Alarm> {
        self.get().map(|(step, ch)| Alarm {
            step,
            joint: if rule == Rule::Classifier { ch as u32 } else { channel_joint(ch as usize) },
        })
    }
}

/// The float an engine computes z in (f64 reference, f32 lanes): the
/// evaluator does its comparisons in the same precision, on the same values,
/// and its CUSUM update is the engines' ([`crate::model::stages::rule`]).
pub trait Sample: Float<Scalar = Self, Mask = bool> + PartialOrd {
    const ZERO: Self;
    const NEG_INFINITY: Self;
    const INFINITY: Self;
    fn is_nan(self) -> bool;
    fn from_real(x: Real) -> Self;
}

macro_rules! sample {
    ($t:ty) => {
        impl Sample for $t {
            const ZERO: Self = 0.0;
            const NEG_INFINITY: Self = <$t>::NEG_INFINITY;
            const INFINITY: Self = <$t>::INFINITY;
            fn is_nan(self) -> bool {
                <$t>::is_nan(self)
            }
            fn from_real(x: Real) -> Self {
                x as $t
            }
        }
    };
}
sample!(f32);
sample!(f64);

/// One instance's evaluation: the rule's memory for every setting at once.
#[derive(Clone, Debug)]
pub struct Evaluator<F: Sample> {
    rule: Rule,
    hs: Vec<u32>,
    /// λ (threshold) or H (CUSUM), ascending.
    thresholds: Vec<F>,
    drift: F,
    /// |z| of the last h_max armed steps (a NaN stored as −∞: it exceeds nothing).
    ring: Vec<[F; 6]>,
    head: usize,
    /// Armed steps seen so far.
    n_armed: u32,
    cusum: [F; 6],
    /// Run length per class (1..=3) for the classifier.
    counts: [u32; 4],
    /// Per h (threshold) or for the whole list (CUSUM, classifier): how many
    /// of the sorted settings have alarmed.
    alarmed: Vec<usize>,
    remaining: usize,
    pub alarms: Vec<EvalAlarm>,
}

impl<F: Sample> Evaluator<F> {
    /// An evaluator for `rule` with CUSUM drift ν (in units of σ̂_r).
    pub fn new(grid: &EvalGrid, rule: Rule, cusum_drift: Real) -> Self {
        let n = grid.len(rule);
        let (thresholds, groups): (Vec<Real>, usize) = match rule {
            Rule::Threshold => (grid.lambda.clone(), grid.h.len()),
            Rule::Classifier => (Vec::new(), 1),
            Rule::Cusum => (grid.cusum_threshold.clone(), 1),
        };
        let window = if rule == Rule::Threshold { grid.h_max() as usize } else { 0 };
        Evaluator {
            rule,
            hs: grid.h.clone(),
            thresholds: thresholds.into_iter().map(F::from_real).collect(),
            drift: F::from_real(cusum_drift),
            ring: vec![[F::NEG_INFINITY; 6]; window],
            head: 0,
            n_armed: 0,
            cusum: [F::ZERO; 6],
            counts: [0; 4],
            alarmed: vec![0; groups],
            remaining: n,
            alarms: vec![EvalAlarm::QUIET; n],
        }
    }

    /// Whether every setting has alarmed (nothing left to watch).
    pub fn done(&self) -> bool {
        self.remaining == 0
    }

    /// Feeds one armed step k (k ≥ 1, k ≥ k_arm) with the normalised residual
    /// z and, for the classifier, the class it picked (0 = no fault).
    pub fn feed(&mut self, k: u32, z: &[F; 6], class: usize) {
        if self.remaining == 0 {
            return;
        }
        self.n_armed += 1;
        match self.rule {
            Rule::Threshold => self.feed_threshold(k, z),
            Rule::Cusum => self.feed_cusum(k, z),
            Rule::Classifier => self.feed_classifier(k, class),
        }
    }

    /// Channel j exceeds λ for h steps ⇔ the minimum of |z_j| over the last
    /// h armed steps exceeds λ; the lowest such channel is the one that fires.
    fn feed_threshold(&mut self, k: u32, z: &[F; 6]) {
        let w = self.ring.len();
        self.head = (self.head + 1) % w;
        let now = z.map(|x| if x.is_nan() { F::NEG_INFINITY } else { x.abs() });
        self.ring[self.head] = now;
        let nl = self.thresholds.len();
        // A window's minimum is at most this step's |z|: when no channel
        // exceeds the lowest threshold still waiting (that of the longest h
        // that has one), nothing can fire now.
        let mut lowest = F::INFINITY;
        for (hi, &a) in self.alarmed.iter().enumerate() {
            if a < nl && self.thresholds[a] < lowest && self.hs[hi] <= self.n_armed {
                lowest = self.thresholds[a];
            }
        }
        if !now.iter().any(|&x| x > lowest) {
            return;
        }
        let mut m = [F::INFINITY; 6];
        let mut depth = 0usize;
        for (hi, &h) in self.hs.iter().enumerate() {
            if h > self.n_armed {
                break; // longer h need more armed steps too
            }
            while depth < h as usize {
                let row = &self.ring[(self.head + w - depth) % w];
                for j in 0..6 {
                    if row[j] < m[j] {
                        m[j] = row[j];
                    }
                }
                depth += 1;
            }
            let mut li = self.alarmed[hi];
            while li < nl {
                let lambda = self.thresholds[li];
                let Some(j) = (0..6).find(|&j| m[j] > lambda) else { break };
                self.alarms[hi * nl + li] = EvalAlarm { step: k, channel: j as u8 };
                self.remaining -= 1;
                li += 1;
            }
            self.alarmed[hi] = li;
        }
    }

    fn feed_cusum(&mut self, k: u32, z: &[F; 6]) {
        for j in 0..6 {
            self.cusum[j] = cusum_sum(self.cusum[j], z[j], self.drift);
        }
        let mut i = self.alarmed[0];
        while i < self.thresholds.len() {
            let big_h = self.thresholds[i];
            let Some(j) = (0..6).find(|&j| self.cusum[j] > big_h) else { break };
            self.alarms[i] = EvalAlarm { step: k, channel: j as u8 };
            self.remaining -= 1;
            i += 1;
        }
        self.alarmed[0] = i;
    }

    fn feed_classifier(&mut self, k: u32, class: usize) {
        for c in 1..4 {
            self.counts[c] = if class == c { self.counts[c] + 1 } else { 0 };
        }
        let mut i = self.alarmed[0];
        while i < self.hs.len() {
            let h = self.hs[i];
            let Some(c) = (1..4).find(|&c| self.counts[c] >= h) else { break };
            self.alarms[i] = EvalAlarm { step: k, channel: c as u8 };
            self.remaining -= 1;
            i += 1;
        }
        self.alarmed[0] = i;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::detector::{Detector, DetectorParams};

    /// Against the model's own detector, one separate detector per setting,
    /// on a random residual sequence with bursts.
    #[test]
    fn every_setting_matches_a_separate_detector() {
        let grid = EvalGrid {
            h: vec![1, 2, 3, 5, 8],
            lambda: vec![0.5, 1.0, 1.5, 2.0, 3.0],
            cusum_threshold: vec![0.5, 2.0, 5.0, 9.0],
        };
        for rule in [Rule::Threshold, Rule::Cusum] {
            for seed in 0..20u64 {
                let mut ev = Evaluator::<f64>::new(&grid, rule, 1.0);
                let arm = 7;
                let zs: Vec<[f64; 6]> = (0..300)
                    .map(|k| std::array::from_fn(|c| crate::model::rng::normal(seed, 0, k, c as u32) * 1.2))
                    .collect();
                for (k, z) in zs.iter().enumerate().skip(1) {
                    if k as u32 >= arm {
                        ev.feed(k as u32, z, 0);
                    }
                }
                for i in 0..grid.len(rule) {
                    let s = grid.setting(rule, i);
                    let mut d = Detector::new(DetectorParams {
                        rule,
                        h: s.h.unwrap_or(1),
                        arm_step: arm,
                        lambda: s.lambda.unwrap_or(1.0),
                        cusum_drift: 1.0,
                        cusum_threshold: s.cusum_threshold.unwrap_or(1.0),
                        sigma_r: [1.0; 6],
                    });
                    for (k, z) in zs.iter().enumerate().skip(1) {
                        d.update_z(k as u32, z, None);
                    }
                    let got = ev.alarms[i].get();
                    assert_eq!(got.map(|a| a.0), d.alarm.map(|a| a.step), "{rule:?} {s:?} seed {seed}");
                    if let (Some((_, ch)), Some(a)) = (got, d.alarm) {
                        assert_eq!(crate::model::detector::channel_joint(ch as usize), a.joint);
                    }
                }
            }
        }
    }
}
