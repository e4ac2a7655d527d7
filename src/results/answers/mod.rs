//! The answers to a study's questions (`[[question]]`, docs/MODEL.md §11.7),
//! from a finished folder's tables: each into `DIR/answers/NAME.csv`,
//! recorded in the folder's ledger, and as text for the terminal (no line
//! wider than [`text::WIDTH`]). `run` answers them after its tables are
//! published; `scara-mc answer DIR` again, from the data alone.
//!
//! Kinds: `calibrate` (λ*(h) per group, [`calibration`], or on a reference
//! group read off every group, [`reference`]), `trade-off` (the compact
//! table of λ*(h) and detection, [`tradeoff`]) and `compare` (the paired
//! comparison of `scara-mc compare`, loss of control among its rows, and
//! which of its differences are settled, [`compare`]).

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use polars::prelude::*;

use super::calibrate::{self, CalibrationRow};
use super::detection::DETECTION;
use super::ledger::{self, Check, Inputs};
use super::table::{read_parquet, write_csv};
use super::text;
use crate::study::questions::{Ask, Question};

mod compare;
mod reference;
mod tradeoff;

pub use crate::results::folder::ANSWERS;

/// The confidence of every answer's intervals and bounds.
pub const CONFIDENCE: f64 = 0.95;

/// A question's answer table, its lines as printed and its decisions.
type Answered = (DataFrame, Vec<String>, Option<Decisions>);

/// One question answered.
pub struct Answer {
    pub name: String,
    pub kind: &'static str,
    /// The answer as printed, each line at most [`text::WIDTH`] wide.
    pub lines: Vec<String>,
    /// `DIR/answers/NAME.csv`.
    pub file: PathBuf,
    /// `DIR/answers/NAME.txt`: `lines` as printed.
    pub printed: PathBuf,
    /// Its decisions on anytime-valid sequences; None for a kind not
    /// decided on them (a calibrate question on a reference group).
    pub decisions: Option<Decisions>,
}

/// An answer's decisions on anytime-valid sequences (docs/MODEL.md §11.7):
/// how many are settled of how many, and each unsettled one in words.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Decisions {
    pub settled: usize,
    pub total: usize,
    pub open: Vec<String>,
    /// For each open one, the factor on the sample that would settle it if
    /// the rates seen held (replicates × it); None where none would.
    pub scales: Vec<Option<f64>>,
}

impl Decisions {
    pub fn all_settled(&self) -> bool {
        self.settled == self.total
    }

    fn absorb(&mut self, o: Decisions) {
        self.settled += o.settled;
        self.total += o.total;
        self.open.extend(o.open);
        self.scales.extend(o.scales);
    }

    /// λ*(h) of each target, group and rule: settled where the row says
    /// so; a row without λ* (no grid λ meets the target yet) is unsettled.
    fn of_calibration<'a>(rows: impl Iterator<Item = &'a CalibrationRow>) -> Decisions {
        let mut d = Decisions::default();
        for r in calibrate::one_per_decision(rows) {
            d.total += 1;
            if r.settled == Some(true) {
                d.settled += 1;
                continue;
            }
            let group = if r.group.is_empty() { String::new() } else { format!(" at {}", text::heading(&r.group)) };
            let h = r.h.map(|h| format!("h = {h}, ")).unwrap_or_default();
            let more = match (r.lambda_star, r.episodes_to_settle) {
                (None, _) => "no λ in the grid meets it yet".to_string(),
                (_, Some(e)) => format!("about {e:.0} more fault-free episodes"),
                (_, None) => "more episodes cannot settle it at the rates seen".to_string(),
            };
            d.open.push(format!("λ*({h}{} {}){group}: {more}", r.rule, r.target));
            let scale = r.episodes_to_settle.zip(r.episodes_at_star).filter(|&(_, n)| n > 0.0);
            d.scales.push(r.lambda_star.and(scale).map(|(more, n)| 1.0 + more / n));
        }
        d
    }
}

/// Answers `questions` from DIR's tables (checked against its ledger as
/// `check` says) and records the answer files in the ledger as written `by`
/// that command.
pub fn answer_with(dir: &Path, questions: &[Question], check: Check, by: &str) -> anyhow::Result<Vec<Answer>> {
    // A study that asks nothing leaves no answers/ folder behind.
    if questions.is_empty() {
        return Ok(Vec::new());
    }
    let mut names = Vec::new();
    if questions.iter().any(|q| q.ask.needs_evaluate()) {
        names.push(DETECTION);
    }
    if questions.iter().any(|q| !q.ask.needs_evaluate()) {
        names.push("runs.parquet");
    }
    let mut inputs = Inputs::open(dir, &names, check)?;
    let answers = ledger::guarded(dir, || answer_all(dir, questions))?;
    let files: Vec<PathBuf> = answers.iter().flat_map(|a| [a.file.clone(), a.printed.clone()]).collect();
    inputs.record(&files, by)?;
    Ok(answers)
}

fn answer_all(dir: &Path, questions: &[Question]) -> anyhow::Result<Vec<Answer>> {
    let folder = dir.join(ANSWERS);
    crate::io::create_own_dir(&folder)?;
    let mut detection: Option<DataFrame> = None;
    let mut out = Vec::new();
    for q in questions {
        let file = folder.join(format!("{}.csv", q.name));
        let answered = match &q.ask {
            Ask::Compare { a, b, by, columns, resolution } => compare::answer(dir, (a, b), by, columns, resolution),
            ask => {
                if detection.is_none() {
                    detection = Some(read_detection(dir).with_context(|| format!("question `{}`", q.name))?);
                }
                let det = detection.as_ref().expect("read above");
                match ask {
                    Ask::Calibrate { targets, on } if on.is_empty() => {
                        calibration(det, targets, q.detection_half_width)
                    }
                    Ask::Calibrate { targets, on } => reference::answer(det, targets, on).map(|(t, l)| (t, l, None)),
                    Ask::TradeOff { targets } => tradeoff::answer(det, targets, q.detection_half_width),
                    Ask::Compare { .. } => unreachable!("answered above"),
                }
            }
        };
        let (mut table, lines, decisions) = answered.with_context(|| format!("question `{}`", q.name))?;
        write_csv(&mut table, &file).with_context(|| format!("writing the answer to `{}`", q.name))?;
        let mut all = text::wrap(&format!("{} ({}): {}", q.name, q.ask.kind(), describe(q)), 4);
        all.extend(lines);
        // The answer as printed, beside its table: what the report shows first.
        let printed = file.with_extension("txt");
        crate::io::write_atomic(&printed, all.iter().map(|l| format!("{l}\n")).collect::<String>().as_bytes())?;
        out.push(Answer { name: q.name.clone(), kind: q.ask.kind(), lines: all, file, printed, decisions });
    }
    Ok(out)
}

fn read_detection(dir: &Path) -> anyhow::Result<DataFrame> {
    let path = dir.join(DETECTION);
    if !path.exists() {
        anyhow::bail!("{} has no {DETECTION}: this question reads a one-pass evaluation ([evaluate])", dir.display());
    }
    read_parquet(&path).with_context(|| format!("reading {}", path.display()))
}

/// The question in words, for the answer's first line.
pub fn describe(q: &Question) -> String {
    let ask = &q.ask;
    let list = |t: &[crate::model::evaluate::Target]| targets_in_words(t);
    match ask {
        Ask::Calibrate { targets, on } if on.is_empty() => format!("λ*(h) per group for {}", list(targets)),
        Ask::Calibrate { targets, on } => {
            format!("every group read at the λ*(h) of {} for {}", text::heading(on), list(targets))
        }
        Ask::TradeOff { targets } => format!("λ*(h) and detection at it for {}", list(targets)),
        Ask::Compare { a, b, .. } => format!("{} against {}, paired", text::heading(b), text::heading(a)),
    }
}

/// Targets in few words: "1, 10 and 100 false alarms per hour; a false-alarm probability of 0.05 per episode".
pub fn targets_in_words(targets: &[crate::model::evaluate::Target]) -> String {
    use crate::model::evaluate::Target;
    let join = |v: Vec<String>| match v.len() {
        0 => String::new(),
        1 => v[0].clone(),
        n => format!("{} and {}", v[..n - 1].join(", "), v[n - 1]),
    };
    let num = |t: &Target| crate::study::number_label(t.value());
    let per_hour: Vec<String> = targets.iter().filter(|t| matches!(t, Target::PerHour(_))).map(num).collect();
    let per_episode: Vec<String> = targets.iter().filter(|t| matches!(t, Target::PerEpisode(_))).map(num).collect();
    let mut parts = Vec::new();
    if !per_hour.is_empty() {
        parts.push(format!("{} false alarms per hour", join(per_hour)));
    }
    if !per_episode.is_empty() {
        parts.push(format!("a false-alarm probability of {} per episode", join(per_episode)));
    }
    parts.join("; ")
}

/// λ*(h) per group: calibration.csv's rows for these targets.
fn calibration(
    det: &DataFrame,
    targets: &[crate::model::evaluate::Target],
    half_width: Option<f64>,
) -> anyhow::Result<Answered> {
    let share = share_per_target(targets.len(), half_width);
    let mut rows: Vec<(CalibrationRow, f64)> = Vec::new();
    let mut fields = Vec::new();
    for &t in targets {
        let (r, g) = calibrate::calibrate_table_sharing(det, t, CONFIDENCE, share)?;
        rows.extend(r.into_iter().map(|r| (r, CONFIDENCE)));
        fields = g;
    }
    let mut table = calibrate::rows_frame(&rows, &fields)?;
    let rows: Vec<CalibrationRow> = rows.into_iter().map(|r| r.0).collect();
    let mut decisions = Decisions::of_calibration(rows.iter());
    let mut lines = calibrate::format_grouped(&rows, CONFIDENCE, false);
    if let Some(w) = half_width {
        let detection = DetectionDecisions::of(&rows, w, share);
        table.hstack_mut(&detection.columns())?;
        lines.push(detection.line(w));
        decisions.absorb(detection.decisions);
    }
    Ok((table, lines, Some(decisions)))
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
        use crate::results::stats::{beta_binomial_cs, least_scale};
        let counts = |r: &CalibrationRow| {
            r.lambda_star?;
            r.fault_case.as_ref()?;
            r.n_detected.zip(r.n_faulty).filter(|&(_, n)| n > 0.0)
        };
        let mut d = Decisions::default();
        let per_row = rows
            .iter()
            .map(|r| {
                let (x, n) = counts(r)?;
                let e = rows.iter().filter(|o| o.target == r.target && counts(o).is_some()).count();
                let level = 1.0 - (1.0 - CONFIDENCE) * share / e as f64;
                let half = |m: f64| {
                    let (lo, hi) = beta_binomial_cs((x * m).round() as u64, (n * m).round() as u64, level);
                    (hi - lo) / 2.0
                };
                let settled = half(1.0) <= w;
                d.total += 1;
                if settled {
                    d.settled += 1;
                } else {
                    let m = least_scale(|m| half(m) <= w, 1e9, 50);
                    let group =
                        if r.group.is_empty() { String::new() } else { format!(" at {}", text::heading(&r.group)) };
                    let h = r.h.map(|h| format!("h = {h}, ")).unwrap_or_default();
                    let more = m.map(|m| format!("about {:.0} more faulty runs", n * m - n)).unwrap_or_default();
                    let case = r.fault_case.as_deref().unwrap_or_default();
                    d.open.push(format!(
                        "detection of {case} at λ*({h}{} {}){group}: ±{:.3}, not yet ±{w}; {more}",
                        r.rule,
                        r.target,
                        half(1.0)
                    ));
                    d.scales.push(m);
                }
                Some((half(1.0), settled))
            })
            .collect();
        DetectionDecisions { per_row, decisions: d }
    }

    /// `detection_settled` and `detection_settle_half_width`, per row.
    fn columns(&self) -> [Column; 2] {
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

/// The answers of `dir` as `run` and `answer` print them.
pub fn format(answers: &[Answer]) -> String {
    let mut s = String::new();
    for a in answers {
        for l in &a.lines {
            s += &text::fit(l);
            s.push('\n');
        }
        s += &format!("  ({})\n", a.file.display());
    }
    s
}
