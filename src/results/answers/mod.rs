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
mod decisions;
mod reference;
mod tradeoff;

pub use decisions::{Decisions, Unsettled};
use decisions::{DetectionDecisions, share_per_target};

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
            Ask::Compare { a, b, by, columns, resolution, ranges } => {
                compare::answer(dir, (a, b), by, columns, (resolution, ranges))
            }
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
        decisions.absorb(detection.into_decisions());
    }
    Ok((table, lines, Some(decisions)))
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
