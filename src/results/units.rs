//! The units a column is shown in: errors in mm or mrad, torques in N·m
//! (N on the prismatic joint), times in s. Tables keep SI; only what is
//! printed or drawn for a reader is scaled.

/// A column's values × `scale` read in `unit`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shown {
    pub scale: f64,
    pub unit: &'static str,
}

const ONE: Shown = Shown { scale: 1.0, unit: "" };

/// How `column` (of runs.parquet, or the summary's `<column>_mean` /
/// `_p95`) is shown. Columns without a physical unit (counts, booleans,
/// probabilities) are shown as they are.
pub fn shown(column: &str) -> Shown {
    let base = column.trim_end_matches("_mean").trim_end_matches("_p95");
    let joint = base.rsplit('_').next().unwrap_or("");
    let is_error = ["rms_err_", "max_err_", "rms_meas_err_"].iter().any(|p| base.starts_with(p));
    if is_error {
        return match joint {
            "q1" | "q2" => Shown { scale: 1e3, unit: "mrad" },
            _ => Shown { scale: 1e3, unit: "mm" },
        };
    }
    if base.starts_with("tau_") {
        return Shown { scale: 1.0, unit: if joint == "q3" { "N" } else { "N·m" } };
    }
    let is_time = ["detection_delay", "alarm_time", "switch_time", "fault_onset", "fault_free_exposure"]
        .contains(&base)
        || base.starts_with("delay_");
    if is_time { Shown { scale: 1.0, unit: "s" } } else { ONE }
}

/// Decimals that show a value to the resolution of an interval `width`
/// wide: two significant digits of the width (at least 0, at most 12).
pub fn decimals_for(width: f64) -> usize {
    if !(width.is_finite() && width > 0.0) {
        return 3;
    }
    (1 - width.log10().floor() as i64).clamp(0, 12) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_torques_and_times_have_their_units() {
        assert_eq!(shown("rms_err_post_xyz"), Shown { scale: 1e3, unit: "mm" });
        assert_eq!(shown("max_err_post_q2_p95"), Shown { scale: 1e3, unit: "mrad" });
        assert_eq!(shown("rms_meas_err_post_q3_mean"), Shown { scale: 1e3, unit: "mm" });
        assert_eq!(shown("tau_tv_q1"), Shown { scale: 1.0, unit: "N·m" });
        assert_eq!(shown("tau_rms_q3"), Shown { scale: 1.0, unit: "N" });
        assert_eq!(shown("detection_delay"), Shown { scale: 1.0, unit: "s" });
        assert_eq!(shown("false_alarm"), ONE);
    }

    #[test]
    fn decimals_follow_the_interval() {
        assert_eq!(decimals_for(0.13), 2); // 0.13
        assert_eq!(decimals_for(2.4), 1); // 2.4
        assert_eq!(decimals_for(37.0), 0);
        assert_eq!(decimals_for(0.0042), 4); // 0.0042
    }
}
