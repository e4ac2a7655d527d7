//! Decision rules on the residual (docs/MODEL.md §7): threshold with h consecutive
//! steps, the classifier with h consecutive steps, and CUSUM.

use serde::{Deserialize, Serialize};

use crate::Real;
use crate::model::mlp::ClassifierWeights;
use crate::model::stages::rule::{class_run, cusum_fires, cusum_sum, run_fires, threshold_run};

/// A decision rule. The discriminants are the shader's tags (held by a test).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rule {
    /// |r_j| > λ σ̂_r,j for h consecutive steps on one channel.
    Threshold = 0,
    /// Score i of the classifier net the largest for h consecutive steps.
    Classifier = 1,
    /// g_j = max(0, g_j + |r_j|/σ̂_r,j − ν) > H on one channel.
    Cusum = 2,
}

/// One detector setting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectorParams {
    pub rule: Rule,
    /// h, consecutive steps (threshold and classifier).
    pub h: u32,
    /// The first armed step, k_arm = first k with k t_s ≥ t_arm.
    pub arm_step: u32,
    /// λ, in units of σ̂_r.
    pub lambda: Real,
    /// ν, CUSUM drift per step, in units of σ̂_r.
    pub cusum_drift: Real,
    /// H, CUSUM threshold.
    pub cusum_threshold: Real,
    /// σ̂_r per channel (q1, q2, q3, q̇1, q̇2, q̇3).
    pub sigma_r: [Real; 6],
}

impl Default for DetectorParams {
    /// The threshold rule with the paper's h = 3, λ = 5, armed from 0.5 s
    /// (step 50), CUSUM ν = 1, H = 20, and unit spreads.
    fn default() -> Self {
        DetectorParams {
            rule: Rule::Threshold,
            h: 3,
            arm_step: 50,
            lambda: 5.0,
            cusum_drift: 1.0,
            cusum_threshold: 20.0,
            sigma_r: [1.0; 6],
        }
    }
}

impl DetectorParams {
    /// The normalised residual z = r/σ̂_r the rules watch.
    pub fn normalise(&self, r: &[Real; 6]) -> [Real; 6] {
        std::array::from_fn(|j| r[j] / self.sigma_r[j])
    }
}

/// An alarm: the step and the joint it names (1-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Alarm {
    pub step: u32,
    pub joint: u32,
}

/// The joint (1-based) that channel j names: j mod 3 + 1.
pub fn channel_joint(channel: usize) -> u32 {
    (channel % 3) as u32 + 1
}

/// Per-instance detector memory. The first alarm latches.
#[derive(Clone, Debug)]
pub struct Detector {
    pub params: DetectorParams,
    /// Run lengths per channel (threshold) or per class (classifier, 1..=3).
    counts: [Real; 6],
    cusum: [Real; 6],
    pub alarm: Option<Alarm>,
}

impl Detector {
    pub fn new(params: DetectorParams) -> Self {
        Detector { params, counts: [0.0; 6], cusum: [0.0; 6], alarm: None }
    }

    /// What the rule accumulates per channel: run lengths (threshold; the
    /// classifier's per class in 1..=3) or CUSUM sums.
    pub fn state(&self) -> [Real; 6] {
        match self.params.rule {
            Rule::Cusum => self.cusum,
            _ => self.counts,
        }
    }

    /// Feeds the residual r_k of step k (k ≥ 1). Returns the alarm if it
    /// fires at this step; later calls return None once one has latched.
    pub fn update(&mut self, k: u32, r: &[Real; 6], classifier: Option<&ClassifierWeights>) -> Option<Alarm> {
        let z = self.params.normalise(r);
        self.update_z(k, &z, classifier)
    }

    /// As [`Detector::update`], from the normalised residual z = r/σ̂_r.
    pub fn update_z(&mut self, k: u32, z: &[Real; 6], classifier: Option<&ClassifierWeights>) -> Option<Alarm> {
        if self.alarm.is_some() || k < self.params.arm_step || k == 0 {
            return None;
        }
        let p = self.params;
        let (z, h) = (*z, Real::from(p.h));
        // The lowest channel (class) that fires names the joint.
        let fired: Option<u32> = match p.rule {
            Rule::Threshold => {
                let mut fired = None;
                for j in 0..6 {
                    self.counts[j] = threshold_run(self.counts[j], z[j], p.lambda);
                    if fired.is_none() && run_fires(self.counts[j], h) {
                        fired = Some(channel_joint(j));
                    }
                }
                fired
            }
            Rule::Classifier => {
                let class = classifier.expect("classifier rule without classifier weights").classify(&z);
                let mut fired = None;
                for c in 1..4 {
                    self.counts[c] = class_run(self.counts[c], class == c);
                    if fired.is_none() && run_fires(self.counts[c], h) {
                        fired = Some(c as u32);
                    }
                }
                fired
            }
            Rule::Cusum => {
                let mut fired = None;
                for j in 0..6 {
                    self.cusum[j] = cusum_sum(self.cusum[j], z[j], p.cusum_drift);
                    if fired.is_none() && cusum_fires(self.cusum[j], p.cusum_threshold) {
                        fired = Some(channel_joint(j));
                    }
                }
                fired
            }
        };
        self.alarm = fired.map(|joint| Alarm { step: k, joint });
        self.alarm
    }
}
