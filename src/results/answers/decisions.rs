//! What of an answer is decided on anytime-valid sequences (docs/MODEL.md
//! §11.7): how many decisions are settled, and what each unsettled one
//! still needs; a `when_answered` run stops on them. λ*(h) and detection
//! at it here; the compare questions' decisions are `compare.rs`'s.

use polars::prelude::*;

use super::CONFIDENCE;
use crate::results::calibrate::{self, CalibrationRow};
use crate::results::stats::{beta_binomial_cs, least_scale};
use crate::results::text;

/// An answer's decisions: settled of how many, and the unsettled ones.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Decisions {
    pub settled: usize,
    pub total: usize,
    pub open: Vec<Unsettled>,
    /// Every decision by name, and whether it is settled (a `when_answered`
    /// run records the round each settled at).
    pub named: Vec<(String, bool)>,
}

/// One unsettled decision.
#[derive(Clone, Debug, PartialEq)]
pub struct Unsettled {
    /// In words: what it is and what it needs.
    pub what: String,
    /// The factor on the sample that would settle it if the rates seen
    /// held (replicates × it); None where none would.
    pub scale: Option<f64>,
}

impl Decisions {
    /// Counts the decision `name`, unsettled with `open` where that is Some.
    pub(super) fn count(&mut self, name: String, open: Option<Unsettled>) {
        self.total += 1;
        self.named.push((name, open.is_none()));
        match open {
            Some(o) => self.open.push(o),
            None => self.settled += 1,
        }
    }

    pub(super) fn absorb(&mut self, o: Decisions) {
        self.settled += o.settled;
        self.total += o.total;
        self.open.extend(o.open);
        self.named.extend(o.named);
    }

    /// λ*(h) of each target, group and rule: settled where the row says
    /// so; a row without λ* (no grid λ meets the target yet) is unsettled.
    pub(super) fn of_calibration<'a>(rows: impl Iterator<Item = &'a CalibrationRow>) -> Decisions {
        let mut d = Decisions::default();
        for r in calibrate::one_per_decision(rows) {
            let name = lambda_star_label(r);
            let open = (r.settled != Some(true)).then(|| {
                let more = match (r.lambda_star, r.episodes_to_settle) {
                    (None, _) => "no λ in the grid meets it yet".to_string(),
                    (_, Some(e)) => format!("about {e:.0} more fault-free episodes"),
                    (_, None) => "more episodes cannot settle it at the rates seen".to_string(),
                };
                let scale = r.episodes_to_settle.zip(r.episodes_at_star).filter(|&(_, n)| n > 0.0);
                let scale = r.lambda_star.and(scale).map(|(more, n)| 1.0 + more / n);
                Unsettled { what: format!("{name}: {more}"), scale }
            });
            d.count(name, open);
        }
        d
    }
}

/// `λ*(h = 3, threshold 10 false alarms per hour) at noise.sigma = 1e-6`.
fn lambda_star_label(r: &CalibrationRow) -> String {
    let group = if r.group.is_empty() { String::new() } else { format!(" at {}", text::heading(&r.group)) };
    let h = r.h.map(|h| format!("h = {h}, ")).unwrap_or_default();
    format!("λ*({h}{} {}){group}", r.rule, r.target)
}

/// The share of α each target's λ* decisions get: 1/T of the question's,
/// half of it where detection at λ* is decided too (the other half).
pub(super) fn share_per_target(targets: usize, half_width: Option<f64>) -> f64 {
    let split = if half_width.is_some() { 0.5 } else { 1.0 };
    split / targets.max(1) as f64
}

/// `half_width = { detection_prob = W }`: detection at each λ* (one
/// decision per row with a faulty case there), settled once its
/// beta-binomial sequence is within ±W; each target's E such decisions
/// share that target's half of α, each at 1 − 0.05 · share / E.
pub(super) struct DetectionDecisions {
    /// Per row: the half-width at its level and whether it is settled.
    per_row: Vec<Option<(f64, bool)>>,
    decisions: Decisions,
}

impl DetectionDecisions {
    pub(super) fn of(rows: &[CalibrationRow], w: f64, share: f64) -> DetectionDecisions {
        // n_detected of n_faulty at λ*, for a row that is a decision.
        let counts = |r: &CalibrationRow| {
            r.lambda_star?;
            r.fault_case.as_ref()?;
            r.n_detected.zip(r.n_faulty).filter(|&(_, n)| n > 0.0)
        };
        let decided: Vec<Option<(f64, f64)>> = rows.iter().map(counts).collect();
        let per_target =
            |r: &CalibrationRow| rows.iter().zip(&decided).filter(|(o, c)| o.target == r.target && c.is_some()).count();
        let mut d = Decisions::default();
        let per_row = rows
            .iter()
            .zip(&decided)
            .map(|(r, c)| {
                let (x, n) = (*c)?;
                let level = 1.0 - (1.0 - CONFIDENCE) * share / per_target(r) as f64;
                let half = |m: f64| {
                    let (lo, hi) = beta_binomial_cs((x * m).round() as u64, (n * m).round() as u64, level);
                    (hi - lo) / 2.0
                };
                let now = half(1.0);
                let settled = now <= w;
                let case = r.fault_case.as_deref().unwrap_or_default();
                let name = format!("detection of {case} at {}", lambda_star_label(r));
                let open = (!settled).then(|| {
                    let scale = least_scale(|m| half(m) <= w, 1e9, 50);
                    let more = scale.map(|m| format!("about {:.0} more faulty runs", n * m - n)).unwrap_or_default();
                    Unsettled { what: format!("{name}: ±{now:.3}, not yet ±{w}; {more}"), scale }
                });
                d.count(name, open);
                Some((now, settled))
            })
            .collect();
        DetectionDecisions { per_row, decisions: d }
    }

    /// `detection_settled` and `detection_settle_half_width`, per row.
    pub(super) fn columns(&self) -> [Column; 2] {
        [
            Column::new("detection_settled".into(), self.per_row.iter().map(|p| p.map(|p| p.1)).collect::<Vec<_>>()),
            Column::new(
                "detection_settle_half_width".into(),
                self.per_row.iter().map(|p| p.map(|p| p.0)).collect::<Vec<_>>(),
            ),
        ]
    }

    pub(super) fn line(&self, w: f64) -> String {
        let d = &self.decisions;
        text::fit(&format!(
            "  detection at λ* within ±{w} on anytime-valid sequences: {} of {} (half of α; the λ* decisions the other half)",
            d.settled, d.total
        ))
    }

    pub(super) fn into_decisions(self) -> Decisions {
        self.decisions
    }
}
