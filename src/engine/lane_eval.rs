//! The one-pass evaluation (`[evaluate]`, docs/MODEL.md §7.6) of a lanes
//! block: the threshold rule's sliding minima and threshold comparisons
//! across the 16 lanes at once, the scalar [`Evaluator`] for the lanes of
//! the other rules. The alarms are those of [`Evaluator`] to the step and
//! channel (tested): the same f32 minima and comparisons, lane by lane.

use crate::engine::simd::{LANES, M, V};
use crate::model::detector::Rule;
use crate::model::evaluate::{EvalAlarm, EvalGrid, Evaluator};
use crate::model::instance::Instance;

/// Each lane's evaluation: the threshold lanes together, the others alone.
pub struct Evals {
    scalar: [Option<Evaluator<f32>>; LANES],
    threshold: Option<ThresholdLanes>,
}

impl Evals {
    /// The evaluations of `block` for `grid` (none without a grid).
    pub fn new(grid: Option<&EvalGrid>, block: &[Instance; LANES]) -> Evals {
        let Some(grid) = grid else { return Evals { scalar: std::array::from_fn(|_| None), threshold: None } };
        let is_threshold = M(std::array::from_fn(|l| block[l].detector.rule == Rule::Threshold));
        let scalar = std::array::from_fn(|l| {
            let d = &block[l].detector;
            (!is_threshold.0[l]).then(|| Evaluator::new(grid, d.rule, d.cusum_drift))
        });
        let threshold = is_threshold.any().then(|| ThresholdLanes::new(grid, is_threshold));
        Evals { scalar, threshold }
    }

    /// Whether lane `l` has settings still waiting for an alarm.
    pub fn waiting(&self, l: usize) -> bool {
        match (&self.scalar[l], &self.threshold) {
            (Some(e), _) => !e.done(),
            (None, Some(t)) => t.member.0[l] && t.remaining[l] > 0,
            (None, None) => false,
        }
    }

    /// Feeds armed step k to the lanes of `fed` (those [`Evals::waiting`]
    /// and armed): their normalised residuals `z` and, for the classifier,
    /// the class each picked. Inlined into each instruction set's block
    /// function, so its vectors use that set's registers.
    #[inline(always)]
    pub fn feed(&mut self, k: u32, fed: M, z: &[V; 6], classes: &[usize; LANES]) {
        if let Some(t) = self.threshold.as_mut() {
            let lanes = fed.and(t.member);
            if lanes.any() {
                t.feed(k, lanes, z);
            }
        }
        for l in (0..LANES).filter(|&l| fed.0[l]) {
            if let Some(e) = self.scalar[l].as_mut() {
                let zl: [f32; 6] = std::array::from_fn(|c| z[c].0[l]);
                e.feed(k, &zl, classes[l]);
            }
        }
    }

    /// Each lane's first alarm per setting (empty without a grid).
    pub fn into_alarms(self) -> [Vec<EvalAlarm>; LANES] {
        let Evals { scalar, threshold } = self;
        let mut vector = threshold.map(|t| t.alarms);
        let mut scalar = scalar.map(|e| e.map(|e| e.alarms));
        std::array::from_fn(|l| match (scalar[l].take(), vector.as_mut()) {
            (Some(a), _) => a,
            (None, Some(v)) => std::mem::take(&mut v[l]),
            (None, None) => Vec::new(),
        })
    }
}

/// The threshold rule's evaluation of the lanes `member`: one ring of the
/// last h_max armed |z| for all lanes (a step a lane is not fed is stored
/// as −∞ there, before its first armed step: its window never reaches it),
/// and per h the λ each lane waits for next.
struct ThresholdLanes {
    member: M,
    hs: Vec<u32>,
    /// λ ascending.
    lambdas: Vec<f32>,
    ring: Vec<[V; 6]>,
    head: usize,
    /// Armed steps fed so far, per lane (exact in f32 below 2^24).
    n_armed: V,
    /// Per h: how many of the λ each lane has alarmed on.
    alarmed: Vec<[usize; LANES]>,
    /// Per h: the λ each lane waits for next (+∞ when none is left).
    pending: Vec<V>,
    remaining: [usize; LANES],
    alarms: [Vec<EvalAlarm>; LANES],
}

impl ThresholdLanes {
    fn new(grid: &EvalGrid, member: M) -> ThresholdLanes {
        let lambdas: Vec<f32> = grid.lambda.iter().map(|&x| x as f32).collect();
        let n = grid.len(Rule::Threshold);
        let first = lambdas.first().copied().unwrap_or(f32::INFINITY);
        ThresholdLanes {
            member,
            hs: grid.h.clone(),
            ring: vec![[V::splat(f32::NEG_INFINITY); 6]; grid.h_max() as usize],
            head: 0,
            n_armed: V::zero(),
            alarmed: vec![[0; LANES]; grid.h.len()],
            pending: vec![V::splat(first); grid.h.len()],
            remaining: std::array::from_fn(|l| if member.0[l] { n } else { 0 }),
            alarms: std::array::from_fn(|l| if member.0[l] { vec![EvalAlarm::QUIET; n] } else { Vec::new() }),
            lambdas,
        }
    }

    /// Channel j of (h, λ) fires ⇔ the minimum of |z_j| over the last h armed
    /// steps exceeds λ; per h, the largest such minimum over the channels
    /// is compared with each lane's pending λ at once.
    #[inline(always)]
    fn feed(&mut self, k: u32, fed: M, z: &[V; 6]) {
        let ninf = V::splat(f32::NEG_INFINITY);
        let now: [V; 6] = std::array::from_fn(|c| {
            fed.select(z[c].map(|x| if x.is_nan() { f32::NEG_INFINITY } else { x.abs() }), ninf)
        });
        let w = self.ring.len();
        self.head = if self.head + 1 == w { 0 } else { self.head + 1 };
        self.ring[self.head] = now;
        self.n_armed = fed.select(self.n_armed + V::splat(1.0), self.n_armed);
        // A window's minimum is at most this step's |z|: where no channel
        // exceeds the lowest λ a lane still waits for, nothing fires.
        let inf = V::splat(f32::INFINITY);
        let mut lowest = inf;
        for (hi, &h) in self.hs.iter().enumerate() {
            lowest = lowest.min(self.n_armed.ge(V::splat(h as f32)).select(self.pending[hi], inf));
        }
        let top = now.iter().fold(ninf, |a, &b| a.max(b));
        if !fed.and(top.gt(lowest)).any() {
            return;
        }
        let mut m = [inf; 6];
        let mut depth = 0usize;
        for hi in 0..self.hs.len() {
            let h = self.hs[hi];
            let eligible = fed.and(self.n_armed.ge(V::splat(h as f32)));
            if !eligible.any() {
                break; // longer h need more armed steps too
            }
            while depth < h as usize {
                let row = &self.ring[(self.head + w - depth) % w];
                for j in 0..6 {
                    m[j] = m[j].min(row[j]);
                }
                depth += 1;
            }
            let largest = m.iter().fold(ninf, |a, &b| a.max(b));
            let fire = eligible.and(largest.gt(self.pending[hi]));
            if fire.any() {
                self.record(k, hi, fire, &m);
            }
        }
    }

    /// The alarms at step k of the lanes `fire` for the h of index `hi`,
    /// whose window minima are `m`: every pending λ some channel exceeds.
    #[inline(never)]
    fn record(&mut self, k: u32, hi: usize, fire: M, m: &[V; 6]) {
        let nl = self.lambdas.len();
        for l in (0..LANES).filter(|&l| fire.0[l]) {
            let mut li = self.alarmed[hi][l];
            while li < nl {
                let lambda = self.lambdas[li];
                let Some(j) = (0..6).find(|&j| m[j].0[l] > lambda) else { break };
                self.alarms[l][hi * nl + li] = EvalAlarm { step: k, channel: j as u8 };
                self.remaining[l] -= 1;
                li += 1;
            }
            self.alarmed[hi][l] = li;
            self.pending[hi].0[l] = self.lambdas.get(li).copied().unwrap_or(f32::INFINITY);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against the scalar evaluator lane by lane, on residual sequences
    /// with bursts and NaN, lanes armed at different steps, some stopping
    /// early (a divergence), and a lane of another rule beside them.
    #[test]
    fn the_lanes_equal_the_scalar_evaluator() {
        let grid = EvalGrid {
            h: vec![1, 2, 3, 5, 8],
            lambda: vec![0.5, 1.0, 1.5, 2.0, 3.0, 4.0],
            cusum_threshold: vec![0.5, 2.0, 5.0],
        };
        for seed in 0..30u64 {
            let block: [Instance; LANES] = std::array::from_fn(|l| {
                let mut i = Instance::default();
                i.detector.rule = if l == 5 { Rule::Cusum } else { Rule::Threshold };
                i
            });
            let arm: [u32; LANES] = std::array::from_fn(|l| 1 + (l as u32 * 7 + seed as u32) % 20);
            let stop: [u32; LANES] = std::array::from_fn(|l| if l % 4 == 1 { 60 + l as u32 * 5 } else { u32::MAX });
            let mut lanes = Evals::new(Some(&grid), &block);
            let mut alone: Vec<Evaluator<f32>> =
                block.iter().map(|i| Evaluator::new(&grid, i.detector.rule, i.detector.cusum_drift)).collect();
            for k in 1..300u32 {
                let z: [V; 6] = std::array::from_fn(|c| {
                    V::from_fn(|l| {
                        let x = crate::model::rng::normal(seed, l as u32, k, c as u32) as f32;
                        if (k + l as u32).is_multiple_of(97) {
                            f32::NAN
                        } else {
                            x * (1.0 + (k % 50 < 5) as u8 as f32 * 2.0)
                        }
                    })
                });
                let fed = M(std::array::from_fn(|l| k >= arm[l] && k < stop[l] && lanes.waiting(l)));
                lanes.feed(k, fed, &z, &[0; LANES]);
                for l in (0..LANES).filter(|&l| k >= arm[l] && k < stop[l]) {
                    alone[l].feed(k, &std::array::from_fn(|c| z[c].0[l]), 0);
                }
            }
            let got = lanes.into_alarms();
            let mut alarmed = 0;
            for l in 0..LANES {
                assert_eq!(got[l], alone[l].alarms, "seed {seed} lane {l}");
                alarmed += got[l].iter().filter(|a| a.get().is_some()).count();
            }
            assert!(alarmed > 0, "seed {seed}: something alarms");
        }
    }
}
