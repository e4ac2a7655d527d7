//! The device's tally of a chunk (shaders/stages/tally.wgsl): where each
//! cell's bins lie in one buffer of u32, the key each instance takes to its
//! cell, and the bins read back as the [`Tally`] the host would have
//! counted from the evaluation words ([`Tally::count`]).

use std::collections::BTreeMap;

use super::layout::TallyKey32;
use crate::Real;
use crate::model::evaluate::EvalGrid;
use crate::model::instance::{Instance, deadline_end};
use crate::results::stats::Histogram;
use crate::results::tally::{SettingTally, Tally};

/// The bins of one chunk: per cell [n_faulty, n_diverged], then per
/// setting [alarms within the deadline, exposure without and with a false
/// alarm, delay to a wrong and to a right joint], each histogram `steps`
/// words (the shader's layout).
pub struct TallyBins {
    /// Per cell of the chunk, in cell order: its settings and first word.
    cells: BTreeMap<u32, (usize, u32)>,
    /// Words in all.
    pub words: u64,
    steps: u32,
    /// Per instance of the chunk, in its order.
    pub keys: Vec<TallyKey32>,
}

impl TallyBins {
    /// The bins of `instances` (a chunk) on a grid of `steps` control steps of
    /// `ts`; None where they would not fit u32 offsets.
    pub fn plan(instances: &[Instance], grid: &EvalGrid, steps: u32, ts: Real, deadline: Real) -> Option<TallyBins> {
        let mut cells: BTreeMap<u32, (usize, u32)> = BTreeMap::new();
        for inst in instances {
            cells.entry(inst.cell).or_insert((grid.len(inst.detector.rule), 0));
        }
        let per_setting = 1 + 4 * steps as u64;
        let mut words = 0u64;
        for (settings, first) in cells.values_mut() {
            *first = u32::try_from(words).ok()?;
            words += 2 + *settings as u64 * per_setting;
        }
        u32::try_from(words).ok()?;
        let keys = instances
            .iter()
            .map(|i| TallyKey32 { bins: cells[&i.cell].1, deadline_end: deadline_end(&i.fault, ts, deadline, steps) })
            .collect();
        Some(TallyBins { cells, words, steps, keys })
    }

    /// Bytes of the bins.
    pub fn bytes(&self) -> u64 {
        4 * self.words
    }

    /// The counts the bins hold, as the host's [`Tally`] holds them (only
    /// nonzero histogram values added, as counting one instance at a time
    /// adds them).
    pub fn tally(&self, bins: &[u32]) -> Tally {
        assert_eq!(bins.len() as u64, self.words, "the chunk's bins read back whole");
        let steps = self.steps as usize;
        let histogram = |words: &[u32]| {
            let mut h = Histogram::default();
            for (v, &c) in words.iter().enumerate().filter(|(_, c)| **c > 0) {
                h.add(v as u32, c as u64);
            }
            h
        };
        let mut t = Tally::default();
        for (&cell, &(settings, first)) in &self.cells {
            let at = &bins[first as usize..];
            let (n_faulty, n_diverged) = (at[0] as u64, at[1] as u64);
            let per_setting = 1 + 4 * steps;
            let tallies = (0..settings)
                .map(|i| {
                    let s = &at[2 + i * per_setting..2 + (i + 1) * per_setting];
                    let h = |which: usize| histogram(&s[1 + which * steps..1 + (which + 1) * steps]);
                    SettingTally {
                        n_faulty,
                        n_diverged,
                        n_alarm_within_deadline: s[0] as u64,
                        exposure: [h(0), h(1)],
                        delay: [h(2), h(3)],
                    }
                })
                .collect();
            t.cells.insert(cell, tallies);
        }
        t
    }
}
