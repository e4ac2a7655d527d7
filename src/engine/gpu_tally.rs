//! The device's tally of a chunk (shaders/stages/tally.wgsl): where each
//! cell's bins lie in one buffer of u32, the key each instance takes to its
//! cell, and the bins read back, cell by cell (`results::tally` makes them
//! the tally the host would have counted from the evaluation words).

use std::collections::BTreeMap;

use super::layout::TallyKey32;
use crate::Real;
use crate::model::evaluate::EvalGrid;
use crate::model::instance::{Instance, deadline_end};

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

/// Words of one setting's bins: its alarms within the deadline, then four
/// histograms of `steps` words.
fn setting_words(steps: u32) -> usize {
    1 + 4 * steps as usize
}

/// Words of one cell's bins: its two counts, then each setting's.
pub fn cell_words(settings: usize, steps: u32) -> u64 {
    2 + (settings * setting_words(steps)) as u64
}

/// Whether a chunk of `instances` touching at most `cells` cells of
/// `settings` each is sure to be tallied on the device when its outcomes keep
/// no alarms: its bins are no more bytes than `settings` words per instance
/// (fewer than the evaluation words, which hold more) and fit the 128 MiB
/// every adapter binds. The estimate counts no alarms in memory then.
pub fn surely_on_device(cells: u64, settings: usize, steps: u32, instances: u64) -> bool {
    let bins = 4 * cells * cell_words(settings, steps);
    bins <= 4 * instances * settings as u64 && bins <= 128 << 20
}

impl TallyBins {
    /// The bins of `instances` (a chunk) on a grid of `steps` control steps of
    /// `ts`; None where they would not fit u32 offsets.
    pub fn plan(instances: &[Instance], grid: &EvalGrid, steps: u32, ts: Real, deadline: Real) -> Option<TallyBins> {
        let mut cells: BTreeMap<u32, (usize, u32)> = BTreeMap::new();
        for inst in instances {
            cells.entry(inst.cell).or_insert((grid.len(inst.detector.rule), 0));
        }
        let mut words = 0u64;
        for (settings, first) in cells.values_mut() {
            *first = u32::try_from(words).ok()?;
            words += cell_words(*settings, steps);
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

    /// The bins as read back, with their layout.
    pub fn counted(self, words: Vec<u32>) -> DeviceTally {
        assert_eq!(words.len() as u64, self.words, "the chunk's bins read back whole");
        DeviceTally { cells: self.cells, steps: self.steps, words }
    }
}

/// A chunk's bins read back from the device; `results::tally::Tally::from_device`
/// turns them into the host's tally.
#[derive(Clone, Debug)]
pub struct DeviceTally {
    cells: BTreeMap<u32, (usize, u32)>,
    steps: u32,
    words: Vec<u32>,
}

/// One setting's bins: the alarms within the deadline, and the histograms
/// over 0..steps of exposure without and with a false alarm and of delay
/// to a wrong and to a right joint.
pub struct SettingBins<'a> {
    pub within_deadline: u32,
    pub histograms: [&'a [u32]; 4],
}

/// One cell's bins: its faulty and diverged runs, and each setting's.
pub struct CellBins<'a> {
    pub n_faulty: u32,
    pub n_diverged: u32,
    pub settings: Vec<SettingBins<'a>>,
}

impl DeviceTally {
    /// Every cell of the chunk, in cell order, with its bins.
    pub fn cells(&self) -> impl Iterator<Item = (u32, CellBins<'_>)> {
        let (steps, per_setting) = (self.steps as usize, setting_words(self.steps));
        self.cells.iter().map(move |(&cell, &(settings, first))| {
            let at = &self.words[first as usize..];
            let settings = (0..settings)
                .map(|i| {
                    let s = &at[2 + i * per_setting..2 + (i + 1) * per_setting];
                    let h = |which: usize| &s[1 + which * steps..1 + (which + 1) * steps];
                    SettingBins { within_deadline: s[0], histograms: [h(0), h(1), h(2), h(3)] }
                })
                .collect();
            (cell, CellBins { n_faulty: at[0], n_diverged: at[1], settings })
        })
    }
}
