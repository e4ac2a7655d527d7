//! Stage 4, switch (docs/MODEL.md §5): when each switching rule moves the
//! TDC from K1 to K2. The f64 reference and the f32 lanes call these; the
//! WGSL twin is `switch_gain` in shaders/stages/switch.wgsl.

use super::{Float, Mask};
use crate::model::controller::SwitchRule;

impl SwitchRule {
    /// Whether the rule switches at this step: `alarm`, the detector fired
    /// now; `tracking`, the tracking rule's |e_i| > α holds now; `oracle_due`,
    /// the step is at or past the oracle's. The switch latches (the caller
    /// keeps it).
    #[inline(always)]
    pub fn fires(self, alarm: bool, tracking: bool, oracle_due: bool) -> bool {
        match self {
            SwitchRule::Detector => alarm,
            SwitchRule::Tracking => tracking,
            SwitchRule::Either => alarm || tracking,
            SwitchRule::Never => false,
            SwitchRule::Oracle => oracle_due,
        }
    }
}

/// The tracking rule's condition: |e_i| > α on any joint, e the measured
/// tracking error (its sign does not matter).
#[inline(always)]
pub fn tracking<F: Float>(e: &[F; 3], alpha: F) -> F::Mask {
    e[0].abs().gt(alpha).or(e[1].abs().gt(alpha)).or(e[2].abs().gt(alpha))
}
