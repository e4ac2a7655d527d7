//! σ̂_r measured at a cell's own conditions (`residual.sigma_r = "at_noise"`,
//! docs/MODEL.md §6.4): the spread the net was trained with comes from a
//! noise-free validation run, so at the study's noise z = r/σ̂_r need not have
//! unit RMS and λ would not be in standard deviations. Here each such cell
//! runs fault-free validation runs of its own (its noise, plant draws,
//! controller and generator; never switching) on a seed of their own, and
//! σ̂_r is rescaled so that z has unit RMS on them, channel by channel.

use super::{Cell, Study};
use crate::Real;
use crate::model::controller::SwitchRule;
use crate::model::faults::FaultKind;
use crate::model::instance::{Generator, Instance};

/// Fault-free validation runs behind each σ̂_r measured at noise.
pub const VALIDATION_RUNS: u32 = 200;

/// Their seed is the study's XOR "validate" (ASCII), so they never are the
/// study's own runs.
pub const VALIDATION_SEED_XOR: u64 = 0x7661_6c69_6461_7465;

/// Whether σ̂_r is the net's own (measured noise-free) or measured per cell.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SigmaR {
    /// The σ̂_r of the weights file (for the parallel generator, of its
    /// noise-free validation run): the paper's.
    #[default]
    NoiseFree,
    /// Rescaled on fault-free validation runs at the cell's own noise.
    AtNoise,
}

impl Study {
    /// Replaces the σ̂_r of every `at_noise` cell by the one measured on its
    /// validation runs. Cells that differ only in fault and detector share
    /// them (neither changes a never-switching fault-free run's residual).
    pub(super) fn measure_sigma_at_noise(&mut self) -> Result<(), (usize, String)> {
        if self.cells.iter().all(|c| c.config.residual.sigma_r == SigmaR::NoiseFree) {
            return Ok(());
        }
        let mut validation =
            Study { replicates: VALIDATION_RUNS, seed: self.seed ^ VALIDATION_SEED_XOR, trace: 0, ..self.clone() };
        // Its cells run on the σ̂_r being rescaled (the net's, or the
        // parallel generator's already recalibrated).
        validation.sigma_r_pending = false;
        validation.context.evaluate = None;
        validation.context.seed = validation.seed;
        let mut measured: Vec<(String, [Real; 6])> = Vec::new();
        for i in 0..self.cells.len() {
            if self.cells[i].config.residual.sigma_r != SigmaR::AtNoise {
                continue;
            }
            if self.cells[i].config.residual.generator == Generator::Iid {
                return Err((i, "the i.i.d. null model draws z itself: there is no residual spread to measure".into()));
            }
            let cell = validation_cell(&self.cells[i]);
            let key = format!("{:?}|{}|{}|{:?}", cell.config, cell.trajectory, cell.predictor, cell.sigma_r);
            let sigma = match measured.iter().find(|(k, _)| *k == key) {
                Some((_, s)) => *s,
                None => {
                    validation.cells = vec![cell];
                    let s = validation.measure().map_err(|e| (i, e))?;
                    measured.push((key, s));
                    s
                }
            };
            self.cells[i].sigma_r = sigma;
        }
        Ok(())
    }

    /// σ̂_r of this one-cell study's runs: its σ̂_r times the pooled z RMS
    /// of each channel over their armed steps.
    fn measure(&self) -> Result<[Real; 6], String> {
        let instances: Vec<Instance> = (0..self.replicates).map(|i| self.instance(i)).collect();
        let outcomes = crate::engine::reference::run_batch(&instances, &self.context, &|_| {});
        let (mut sq, mut n) = ([0.0; 6], [0.0; 6]);
        for o in &outcomes {
            for c in 0..6 {
                if let Some(rms) = o.z_rms[c] {
                    sq[c] += o.z_steps as Real * rms * rms;
                    n[c] += o.z_steps as Real;
                }
            }
        }
        if n.contains(&0.0) {
            let lost: Vec<u32> = outcomes.iter().filter_map(|o| o.diverged_step).collect();
            if let Some(&first) = lost.iter().min() {
                // The arm ran away: no residual to measure, and not for want of an armed step.
                let why = self.mbar_outside(&self.cells[0]).unwrap_or_else(|| {
                    "check the controller's gains (controller.mbar is inside the range that keeps the time-delay estimate stable)".into()
                });
                return Err(format!(
                    "its fault-free validation runs lose control ({} of {} past the divergence bound, the first at t = {:.2} s): the controller does not hold this arm: {why}",
                    lost.len(),
                    outcomes.len(),
                    first as Real * self.context.ts
                ));
            }
            return Err("its validation runs have no armed fault-free step to measure σ̂_r on (is the episode longer than t_arm?)".into());
        }
        let base = self.cells[0].sigma_r;
        Ok(std::array::from_fn(|c| (base[c] * (sq[c] / n[c]).sqrt()).max(1e-12)))
    }
}

/// The cell as its validation runs see it: no fault, never switching.
fn validation_cell(cell: &Cell) -> Cell {
    let mut c = cell.clone();
    c.config.fault.kind = FaultKind::None;
    c.config.controller.switching = SwitchRule::Never;
    c
}
