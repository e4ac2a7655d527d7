//! `scara-mc calibrate`: the threshold each h needs for a false-alarm
//! target, from a one-pass evaluation's `detection.parquet`, and what the
//! faulty cells detect at it.
//!
//! A group is the cells that agree on every swept field outside `fault.` and
//! on the rule: its one fault-free cell sets λ*(h) (H* for CUSUM), the
//! smallest evaluated threshold whose one-sided upper confidence bound on
//! the false-alarm rate (exact Poisson) or per-episode probability
//! (Clopper–Pearson) meets the target; its faulty cells report detection at
//! that threshold.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context as _, bail};
use polars::prelude::*;

use crate::results::detection::DETECTION;
use crate::results::ledger::{self, Check, Inputs};
use crate::results::stats::{beta_binomial_cs, clopper_pearson, gamma_poisson_cs, garwood, least_scale};
use crate::results::table::{distinct, f64_column, read_parquet, write_csv};

pub use crate::model::evaluate::Target;

/// The one-sided upper bound at `confidence` for x false alarms in
/// `episodes` fault-free episodes with `hours` of exposure, in the target's
/// terms (a rate per hour or a probability per episode).
fn upper(target: Target, x: f64, episodes: f64, hours: f64, confidence: f64) -> f64 {
    // A one-sided bound at C is the upper end of the two-sided interval at 2C − 1.
    let two_sided = 2.0 * confidence - 1.0;
    match target {
        Target::PerHour(_) => garwood(x, hours, two_sided).1,
        Target::PerEpisode(_) => clopper_pearson(x, episodes, two_sided).1,
    }
}

/// One row of calibration.csv.
#[derive(Clone, Debug)]
pub struct CalibrationRow {
    /// The false-alarm target this row's λ* meets.
    pub target: Target,
    /// (field, value) of the group, as the detection table prints them.
    pub group: Vec<(String, String)>,
    pub rule: String,
    pub h: Option<u32>,
    /// The faulty cell the detection columns describe (None: the group has none).
    pub fault_case: Option<String>,
    pub fault_type: Option<String>,
    pub lambda_star: Option<f64>,
    pub false_alarms_per_hour: Option<f64>,
    pub false_alarms_per_hour_hi: Option<f64>,
    pub false_alarm_prob: Option<f64>,
    pub false_alarm_prob_hi: Option<f64>,
    /// The upper ends of the (two-sided, at the confidence) confidence
    /// sequences at λ*: gamma–Poisson for the rate, beta-binomial for the
    /// probability ([`crate::results::stats::gamma_poisson_cs`]). They hold
    /// however often the table was looked at before, as the `_hi` bounds
    /// (fixed-n) do not.
    pub false_alarms_per_hour_cs_hi: Option<f64>,
    pub false_alarm_prob_cs_hi: Option<f64>,
    /// Whether λ* is settled on confidence sequences (section 11.5.2 of
    /// docs/MODEL.md): the sequence's upper end at λ* meets the target, and
    /// its lower end at the next smaller λ misses it; None without a λ*.
    pub settled: Option<bool>,
    /// The level each decision's sequences are taken at: the confidence's
    /// α shared by Bonferroni among the table's decisions, 1 − α/D.
    pub settled_confidence: Option<f64>,
    /// The further fault-free episodes that would settle λ* if the counts
    /// grew in proportion (0 when settled; None where the point estimates
    /// lie on the wrong side of the target, so more episodes cannot).
    pub episodes_to_settle: Option<f64>,
    /// Fault-free episodes at λ* (what `episodes_to_settle` adds to).
    pub episodes_at_star: Option<f64>,
    pub detection: [Option<f64>; 11],
    /// The beta-binomial confidence sequence for the detection probability
    /// at λ* (at the confidence): valid however often it was looked at.
    pub detection_prob_cs: Option<(f64, f64)>,
    /// Detected runs at λ* (how many delays the delay columns rest on),
    /// of the faulty runs there.
    pub n_detected: Option<f64>,
    pub n_faulty: Option<f64>,
    /// Why there is no λ*: what the target needs.
    pub note: String,
}

/// The detection columns reported at λ*, in calibration.csv's order.
pub const DETECTION_COLUMNS: [&str; 11] = [
    "detection_prob",
    "detection_prob_lo",
    "detection_prob_hi",
    "delay_mean",
    "delay_mean_lo",
    "delay_mean_hi",
    "delay_median",
    "delay_p95",
    "excess_detection_prob",
    "excess_detection_prob_lo",
    "excess_detection_prob_hi",
];

/// The rows of a detection table, read once.
pub(crate) struct Table {
    pub(crate) n: usize,
    strings: BTreeMap<String, Vec<Option<String>>>,
    numbers: BTreeMap<String, Vec<Option<f64>>>,
}

impl Table {
    pub(crate) fn str(&self, name: &str, i: usize) -> Option<&str> {
        self.strings[name][i].as_deref()
    }

    pub(crate) fn num(&self, name: &str, i: usize) -> Option<f64> {
        self.numbers[name][i]
    }
}

pub(crate) fn read_table(df: &DataFrame, group_fields: &[String]) -> anyhow::Result<Table> {
    let mut strings = BTreeMap::new();
    let mut numbers = BTreeMap::new();
    for name in group_fields.iter().map(String::as_str).chain(["case", "rule", "fault_type"]) {
        strings.insert(name.to_string(), crate::results::table::labels(df, name)?);
    }
    let mut nums: Vec<&str> =
        vec!["h", "lambda", "cusum_threshold", "n_runs", "n_false_alarm", "fault_free_exposure_hours"];
    nums.extend(["false_alarms_per_hour", "false_alarm_prob", "n_detected", "n_faulty"]);
    nums.extend(DETECTION_COLUMNS);
    for name in nums {
        numbers.insert(name.to_string(), f64_column(df, name)?);
    }
    Ok(Table { n: df.height(), strings, numbers })
}

/// Episodes beyond `n` the target needs at the observed false-alarm
/// frequency (scaling x, n and the exposure together); None when the
/// observed frequency itself misses the target (more episodes cannot help).
fn episodes_needed(target: Target, x: f64, n: f64, hours: f64, confidence: f64) -> Option<f64> {
    if !(observed(target, (x, n, hours)) < target.value()) {
        return None;
    }
    let ok = |m: f64| upper(target, x * m, n * m, hours * m, confidence) <= target.value();
    let m = least_scale(ok, 1e12, 60)?;
    Some((n * m - n).ceil())
}

/// The rate or probability the counts show, as `target` is stated.
fn observed(target: Target, (x, n, hours): Counts) -> f64 {
    match target {
        Target::PerHour(_) => x / hours,
        Target::PerEpisode(_) => x / n,
    }
}

/// Calibrates every group of DIR's detection table for each target and
/// writes DIR/calibration.csv (the targets' rows one after the other),
/// detection.parquet checked against the folder's ledger first.
pub fn calibrate(dir: &Path, targets: &[Target], confidence: f64) -> anyhow::Result<Vec<CalibrationRow>> {
    calibrate_with(dir, targets, confidence, Check::Verify, "calibrate")
}

/// [`calibrate`], its input checked or not (`check`), calibration.csv
/// recorded in the ledger as written `by` that command.
pub fn calibrate_with(
    dir: &Path,
    targets: &[Target],
    confidence: f64,
    check: Check,
    by: &str,
) -> anyhow::Result<Vec<CalibrationRow>> {
    check_request(targets, confidence)?;
    let mut inputs = Inputs::open(dir, &[DETECTION], check)?;
    let rows = ledger::guarded(dir, || calibrate_rows(dir, targets, confidence))?;
    inputs.record(&[dir.join(CALIBRATION)], by)?;
    Ok(rows)
}

/// The file [`calibrate`] writes.
pub const CALIBRATION: &str = "calibration.csv";

/// The targets and confidence, refused before any file is read.
fn check_request(targets: &[Target], confidence: f64) -> anyhow::Result<()> {
    if !(confidence > 0.5 && confidence < 1.0) {
        bail!("--confidence must lie in (0.5, 1), got {confidence}");
    }
    if targets.is_empty() {
        bail!("no false-alarm target given");
    }
    for t in targets {
        t.check().map_err(anyhow::Error::msg)?;
    }
    Ok(())
}

fn calibrate_rows(dir: &Path, targets: &[Target], confidence: f64) -> anyhow::Result<Vec<CalibrationRow>> {
    let path = dir.join(DETECTION);
    if !path.exists() {
        bail!(
            "{} has no {DETECTION}: calibrate reads a one-pass evaluation (a study with [evaluate]); run one first",
            dir.display()
        );
    }
    let df = read_parquet(&path).with_context(|| format!("reading {}", path.display()))?;
    // The file keeps the targets of earlier calls (at their confidence),
    // each asked again in its place, the new ones after them.
    let mut every: Vec<(Target, f64)> = earlier_targets(&dir.join(CALIBRATION))?;
    for t in targets {
        match every.iter_mut().find(|(e, _)| e == t) {
            Some(e) => e.1 = confidence,
            None => every.push((*t, confidence)),
        }
    }
    let mut written = Vec::new();
    let mut asked = Vec::new();
    let mut group_fields = Vec::new();
    for (target, c) in every {
        let (r, g) = calibrate_table(&df, target, c)?;
        if targets.contains(&target) {
            asked.extend(r.iter().cloned());
        }
        written.extend(r.into_iter().map(|row| (row, c)));
        group_fields = g;
    }
    write_rows(&written, &group_fields, &dir.join(CALIBRATION))?;
    Ok(asked)
}

/// The targets and confidences calibration.csv holds (none where it is
/// absent; 95 % where a file of an earlier version has no confidence).
pub fn earlier_targets(path: &Path) -> anyhow::Result<Vec<(Target, f64)>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let df = crate::results::table::read_csv(path).with_context(|| format!("reading {}", path.display()))?;
    let kinds = crate::results::table::strs(&df, "target")?;
    let values = f64_column(&df, "target_value")?;
    let confidence = f64_column(&df, "confidence").unwrap_or_else(|_| vec![Some(0.95); df.height()]);
    let mut out: Vec<(Target, f64)> = Vec::new();
    for ((kind, v), c) in kinds.iter().zip(values).zip(confidence) {
        let Some(v) = v else { continue };
        let t = if kind == "fap" { Target::PerEpisode(v) } else { Target::PerHour(v) };
        if !out.iter().any(|(e, _)| *e == t) {
            out.push((t, c.unwrap_or(0.95)));
        }
    }
    Ok(out)
}

/// The fields that tell groups apart in a detection table: the swept fields
/// (between `case` and `rule`) outside `fault.`.
pub fn group_fields(df: &DataFrame) -> anyhow::Result<Vec<String>> {
    let names: Vec<String> = df.get_column_names().iter().map(|c| c.to_string()).collect();
    let (Some(a), Some(b)) = (names.iter().position(|c| c == "case"), names.iter().position(|c| c == "rule")) else {
        bail!("the table lacks the `case` and `rule` columns of a detection table");
    };
    Ok(names[a + 1..b].iter().filter(|c| !c.starts_with("fault.")).cloned().collect())
}

/// [`calibrate`] on a detection table in memory; returns the rows and the group fields.
pub fn calibrate_table(
    df: &DataFrame,
    target: Target,
    confidence: f64,
) -> anyhow::Result<(Vec<CalibrationRow>, Vec<String>)> {
    calibrate_table_sharing(df, target, confidence, 1.0)
}

/// [`calibrate_table`] with the target's decisions on sequences given only
/// `share` of α = 1 − confidence (a question of T targets gives each 1/T,
/// so that all its decisions hold together at the confidence); λ* and the
/// fixed-n bounds are at the confidence as before.
pub fn calibrate_table_sharing(
    df: &DataFrame,
    target: Target,
    confidence: f64,
    share: f64,
) -> anyhow::Result<(Vec<CalibrationRow>, Vec<String>)> {
    // The swept fields sit between `case` and `rule`.
    let group_fields = group_fields(df)?;
    let t = read_table(df, &group_fields)?;

    // Rows by (group, rule) → fault-free rows and faulty rows.
    type Key = (Vec<Option<String>>, String);
    let mut groups: BTreeMap<Key, (Vec<usize>, Vec<usize>)> = BTreeMap::new();
    for i in 0..t.n {
        let key: Vec<Option<String>> = group_fields.iter().map(|f| t.str(f, i).map(str::to_string)).collect();
        let rule = t.str("rule", i).unwrap_or("").to_string();
        let e = groups.entry((key, rule)).or_default();
        if t.str("fault_type", i) == Some("none") { e.0.push(i) } else { e.1.push(i) }
    }
    let mut rows = Vec::new();
    let mut decisions: Vec<Decision> = Vec::new();
    // Groups in the order of their values, numbers as numbers (1e-6 before 1e-5).
    let mut groups: Vec<_> = groups.into_iter().collect();
    let text = |k: &[Option<String>]| k.iter().map(|v| v.clone().unwrap_or_default()).collect::<Vec<_>>();
    groups.sort_by(|a, b| crate::results::compare::numeric_order(&text(&a.0.0), &text(&b.0.0)).then(a.0.1.cmp(&b.0.1)));
    for ((key, rule), (free, faulty)) in &groups {
        if rule == "classifier" {
            continue; // no threshold to calibrate
        }
        let group: Vec<(String, String)> =
            group_fields.iter().zip(key).map(|(f, v)| (f.clone(), v.clone().unwrap_or_default())).collect();
        let cases: std::collections::BTreeSet<&str> = free.iter().filter_map(|&i| t.str("case", i)).collect();
        if cases.len() > 1 {
            bail!(
                "the group {group:?} ({rule}) has {} fault-free cases ({}): calibrate needs one fault-free cell per group",
                cases.len(),
                cases.into_iter().collect::<Vec<_>>().join(", ")
            );
        }
        // The threshold column of this rule, and h (none for CUSUM).
        let thr = if rule == "cusum" { "cusum_threshold" } else { "lambda" };
        let mut hs: Vec<Option<u32>> = free.iter().map(|&i| t.num("h", i).map(|h| h as u32)).collect();
        hs.sort();
        hs.dedup();
        for h in hs {
            let mut cands: Vec<usize> =
                free.iter().copied().filter(|&i| t.num("h", i).map(|v| v as u32) == h).collect();
            cands.sort_by(|&x, &y| t.num(thr, x).unwrap_or(f64::NAN).total_cmp(&t.num(thr, y).unwrap_or(f64::NAN)));
            let counts = |i: usize| -> Counts {
                let num = |name: &str| t.num(name, i).unwrap_or(0.0);
                (num("n_false_alarm"), num("n_runs"), num("fault_free_exposure_hours"))
            };
            let bound = |i: usize| {
                let (x, n, hours) = counts(i);
                upper(target, x, n, hours, confidence)
            };
            let star = cands.iter().copied().find(|&i| bound(i) <= target.value());
            let mut note = String::new();
            if star.is_none()
                && let Some(&last) = cands.last()
            {
                let (x, n, hours) = counts(last);
                let lam = t.num(thr, last).unwrap_or(f64::NAN);
                note = match episodes_needed(target, x, n, hours, confidence) {
                    Some(more) => format!(
                        "no evaluated {thr} qualifies: at the largest ({lam}), {x} false alarms in {n} episodes; the target needs about {more} more fault-free episodes"
                    ),
                    None => format!(
                        "no evaluated {thr} qualifies: even the largest ({lam}) alarms more often than the target ({x} in {n} episodes); evaluate larger values"
                    ),
                };
            }
            let fa = |name: &str| star.and_then(|i| t.num(name, i));
            let two_sided = 2.0 * confidence - 1.0;
            let fa_hi = star.map(|i| {
                let (x, n, hours) = counts(i);
                let cs = (
                    gamma_poisson_cs(x as u64, hours, confidence).1,
                    beta_binomial_cs(x as u64, n as u64, confidence).1,
                );
                (garwood(x, hours, two_sided).1, clopper_pearson(x, n, two_sided).1, cs)
            });
            let lambda_star = star.and_then(|i| t.num(thr, i));
            let base = CalibrationRow {
                target,
                group: group.clone(),
                rule: rule.clone(),
                h,
                fault_case: None,
                fault_type: None,
                lambda_star,
                false_alarms_per_hour: fa("false_alarms_per_hour"),
                false_alarms_per_hour_hi: fa_hi.map(|v| v.0),
                false_alarm_prob: fa("false_alarm_prob"),
                false_alarm_prob_hi: fa_hi.map(|v| v.1),
                false_alarms_per_hour_cs_hi: fa_hi.map(|v| v.2.0),
                false_alarm_prob_cs_hi: fa_hi.map(|v| v.2.1),
                settled: None,
                settled_confidence: None,
                episodes_to_settle: None,
                episodes_at_star: None,
                detection: [None; 11],
                detection_prob_cs: None,
                n_detected: None,
                n_faulty: None,
                note,
            };
            let first_row = rows.len();
            let faulty_cases: std::collections::BTreeSet<&str> =
                faulty.iter().filter_map(|&i| t.str("case", i)).collect();
            if let Some(star) = star {
                // Its rows: one per faulty case, or the fault-free one alone.
                let rows = first_row..first_row + faulty_cases.len().max(1);
                let below = cands.iter().position(|&i| i == star).filter(|&p| p > 0).map(|p| counts(cands[p - 1]));
                decisions.push(Decision { rows, star: counts(star), below });
            }
            if faulty_cases.is_empty() {
                rows.push(base);
                continue;
            }
            for case in faulty_cases {
                let at = faulty.iter().copied().find(|&i| {
                    t.str("case", i) == Some(case)
                        && t.num("h", i).map(|v| v as u32) == h
                        && lambda_star.is_some()
                        && t.num(thr, i) == lambda_star
                });
                let mut row = base.clone();
                row.fault_case = Some(case.to_string());
                row.fault_type = faulty
                    .iter()
                    .find(|&&i| t.str("case", i) == Some(case))
                    .and_then(|&i| t.str("fault_type", i).map(str::to_string));
                if let Some(i) = at {
                    row.detection = DETECTION_COLUMNS.map(|c| t.num(c, i));
                    row.n_detected = t.num("n_detected", i);
                    row.n_faulty = t.num("n_faulty", i);
                    row.detection_prob_cs = row
                        .n_detected
                        .zip(row.n_faulty)
                        .filter(|&(_, n)| n > 0.0)
                        .map(|(x, n)| beta_binomial_cs(x as u64, n as u64, confidence));
                }
                rows.push(row);
            }
        }
    }
    settle(&mut rows, &decisions, target, 1.0 - (1.0 - confidence) * share);
    Ok((rows, group_fields))
}

/// False alarms, fault-free episodes and their hours at one λ.
type Counts = (f64, f64, f64);

/// One λ*(h) decision of a calibration: its rows, with the counts at λ*
/// and at the next smaller λ.
struct Decision {
    rows: std::ops::Range<usize>,
    star: Counts,
    below: Option<Counts>,
}

/// Marks each decision's rows settled or not, the table's α shared among
/// its decisions (Bonferroni), with the episodes that would settle it.
fn settle(rows: &mut [CalibrationRow], decisions: &[Decision], target: Target, confidence: f64) {
    let level = 1.0 - (1.0 - confidence) / decisions.len().max(1) as f64;
    for d in decisions {
        let done = settled(target, d.star, d.below, level, 1.0);
        let more = if done { Some(0.0) } else { episodes_to_settle(target, d, level) };
        for row in &mut rows[d.rows.clone()] {
            (row.settled, row.settled_confidence, row.episodes_to_settle) = (Some(done), Some(level), more);
            row.episodes_at_star = Some(d.star.1);
        }
    }
}

/// The target quantity's confidence sequence at `level` on counts scaled by `m`.
fn sequence(target: Target, (x, n, hours): Counts, level: f64, m: f64) -> (f64, f64) {
    let (x, n) = ((x * m).round() as u64, (n * m).round() as u64);
    match target {
        Target::PerHour(_) => gamma_poisson_cs(x, hours * m, level),
        Target::PerEpisode(_) => beta_binomial_cs(x, n, level),
    }
}

/// Settled: the sequence's upper end at λ* meets the target, and its lower
/// end at the next smaller λ exceeds it (or λ* is the grid's smallest).
fn settled(target: Target, star: Counts, below: Option<Counts>, level: f64, m: f64) -> bool {
    let v = target.value();
    sequence(target, star, level, m).1 <= v && below.is_none_or(|b| sequence(target, b, level, m).0 > v)
}

/// As [`episodes_needed`]: the smallest common scale of the counts that
/// settles the decision, as further episodes; None where the point
/// estimates are on the wrong side of the target.
fn episodes_to_settle(target: Target, d: &Decision, level: f64) -> Option<f64> {
    let v = target.value();
    if !(observed(target, d.star) < v) || d.below.is_some_and(|b| !(observed(target, b) > v)) {
        return None;
    }
    let m = least_scale(|m| settled(target, d.star, d.below, level, m), 1e9, 50)?;
    Some((d.star.1 * m - d.star.1).ceil())
}

/// Writes calibration rows, each with the confidence it was found at, to `path`.
fn write_rows(rows: &[(CalibrationRow, f64)], group_fields: &[String], path: &Path) -> anyhow::Result<()> {
    write_csv(&mut rows_frame(rows, group_fields)?, path)
}

/// The columns a table of calibrated rows starts with: `target` (its
/// kind), `target_value`, and one per group field, from each row's target
/// and group (calibration.csv's and a reference question's answer alike).
pub fn target_columns<'a>(
    rows: impl Iterator<Item = (Target, &'a [(String, String)])> + Clone,
    group_fields: &[String],
) -> Vec<Column> {
    let (kind, value): (Vec<&str>, Vec<f64>) = rows
        .clone()
        .map(|(target, _)| match target {
            Target::PerHour(v) => ("fa_per_hour", v),
            Target::PerEpisode(v) => ("fap", v),
        })
        .unzip();
    let mut cols = vec![Column::new("target".into(), kind), Column::new("target_value".into(), value)];
    for (g, name) in group_fields.iter().enumerate() {
        let values: Vec<String> = rows.clone().map(|(_, group)| group[g].1.clone()).collect();
        cols.push(Column::new(name.as_str().into(), values));
    }
    cols
}

/// calibration.csv's table of rows, each with the confidence it was found at.
pub fn rows_frame(rows: &[(CalibrationRow, f64)], group_fields: &[String]) -> anyhow::Result<DataFrame> {
    let confidence: Vec<f64> = rows.iter().map(|r| r.1).collect();
    let rows: Vec<&CalibrationRow> = rows.iter().map(|r| &r.0).collect();
    let rows = rows.as_slice();
    let mut cols = target_columns(rows.iter().map(|r| (r.target, r.group.as_slice())), group_fields);
    cols.push(Column::new("rule".into(), rows.iter().map(|r| r.rule.clone()).collect::<Vec<_>>()));
    cols.push(Column::new("fault_case".into(), rows.iter().map(|r| r.fault_case.clone()).collect::<Vec<_>>()));
    cols.push(Column::new("fault_type".into(), rows.iter().map(|r| r.fault_type.clone()).collect::<Vec<_>>()));
    cols.push(Column::new("h".into(), rows.iter().map(|r| r.h).collect::<Vec<_>>()));
    let f = |name: &str, get: fn(&CalibrationRow) -> Option<f64>| {
        Column::new(name.into(), rows.iter().map(|r| get(r)).collect::<Vec<_>>())
    };
    cols.push(f("lambda_star", |r| r.lambda_star));
    cols.push(f("false_alarms_per_hour", |r| r.false_alarms_per_hour));
    cols.push(f("false_alarms_per_hour_hi", |r| r.false_alarms_per_hour_hi));
    cols.push(f("false_alarm_prob", |r| r.false_alarm_prob));
    cols.push(f("false_alarm_prob_hi", |r| r.false_alarm_prob_hi));
    cols.push(f("false_alarms_per_hour_cs_hi", |r| r.false_alarms_per_hour_cs_hi));
    cols.push(f("false_alarm_prob_cs_hi", |r| r.false_alarm_prob_cs_hi));
    cols.push(Column::new("settled".into(), rows.iter().map(|r| r.settled).collect::<Vec<_>>()));
    cols.push(f("settled_confidence", |r| r.settled_confidence));
    cols.push(f("episodes_to_settle", |r| r.episodes_to_settle));
    for (j, name) in DETECTION_COLUMNS.iter().enumerate() {
        cols.push(Column::new((*name).into(), rows.iter().map(|r| r.detection[j]).collect::<Vec<_>>()));
    }
    cols.push(f("detection_prob_cs_lo", |r| r.detection_prob_cs.map(|c| c.0)));
    cols.push(f("detection_prob_cs_hi", |r| r.detection_prob_cs.map(|c| c.1)));
    cols.push(Column::new("note".into(), rows.iter().map(|r| r.note.clone()).collect::<Vec<_>>()));
    // Last: the group fields are the columns between target_value and rule.
    cols.push(Column::new("confidence".into(), confidence));
    Ok(DataFrame::new(rows.len(), cols)?)
}

/// The printed answer, grouped: per target a line saying what λ* is, per
/// group (and rule) a heading naming its fields, then one line per h and
/// faulty case (the h of [`shown_h`], or every h with `all_h`;
/// calibration.csv has every h). No line is wider than
/// [`text::WIDTH`](crate::results::text::WIDTH).
pub fn format_grouped(rows: &[CalibrationRow], confidence: f64, all_h: bool) -> Vec<String> {
    use crate::results::text::{Table, heading, num, with_interval, wrap};
    let mut every_h: Vec<u32> = rows.iter().filter_map(|r| r.h).collect();
    every_h.sort_unstable();
    every_h.dedup();
    let hs = if all_h { every_h.clone() } else { shown_h(&every_h) };
    let mut lines = Vec::new();
    let targets = distinct(rows.iter().map(|r| r.target));
    for target in targets {
        lines.extend(wrap(
            &format!(
                "  for {target}: λ* is the smallest evaluated threshold whose one-sided {:.0} % upper bound meets it; at λ*, detection and excess in-time detection with 95 % intervals",
                confidence * 100.0
            ),
            4,
        ));
        let groups =
            distinct(rows.iter().filter(|r| r.target == target).map(|r| (r.group.as_slice(), r.rule.as_str())));
        for (group, rule) in groups {
            let name =
                if group.is_empty() { format!("every cell ({rule})") } else { format!("{} ({rule})", heading(group)) };
            lines.extend(wrap(&format!("  {name}"), 4));
            let mut t =
                Table::new(&["h", "λ*", "FA/h hi", "fault", "P(detect)", "excess P(in time)", "delay s", "p95 s"]);
            let mut notes = Vec::new();
            let of_group = rows.iter().filter(|r| r.target == target && r.group == group && r.rule == rule);
            for r in of_group.filter(|r| r.h.is_none_or(|h| hs.contains(&h))) {
                let d = &r.detection;
                t.row(vec![
                    r.h.map_or("-".into(), |h| h.to_string()),
                    r.lambda_star.map_or("-".into(), crate::study::number_label),
                    num(r.false_alarms_per_hour_hi, 2),
                    r.fault_case.clone().unwrap_or_else(|| "-".into()),
                    with_interval(d[0], d[1], d[2], 3),
                    with_interval(d[8], d[9], d[10], 3),
                    num(d[3], 3),
                    num(d[7], 3),
                ]);
                let note = format!("h = {}: {}", r.h.map_or("-".into(), |h| h.to_string()), r.note);
                if !r.note.is_empty() && !notes.contains(&note) {
                    notes.push(note);
                }
            }
            lines.extend(t.lines(4));
            for n in notes {
                lines.extend(wrap(&format!("    {n}"), 6));
            }
        }
        if let Some(line) = settled_line(rows.iter().filter(|r| r.target == target)) {
            lines.extend(wrap(&line, 4));
        }
    }
    if let Some(remark) = h_remark(&hs, &every_h) {
        lines.push(format!("  ({remark}; the answer file has every h)"));
    }
    lines
}

/// One row per decision, λ*(h) of a target, group and rule: the rows of
/// one (one per faulty case) agree on it.
pub fn one_per_decision<'a>(rows: impl Iterator<Item = &'a CalibrationRow>) -> Vec<&'a CalibrationRow> {
    let mut seen = Vec::new();
    rows.filter(|r| {
        let key = (r.target, r.group.clone(), r.rule.clone(), r.h);
        !seen.contains(&key) && {
            seen.push(key);
            true
        }
    })
    .collect()
}

/// How many of a target's λ*(h) its confidence sequences settle, and what
/// the others need; None where there is no λ*.
fn settled_line<'a>(rows: impl Iterator<Item = &'a CalibrationRow>) -> Option<String> {
    let decisions: Vec<&CalibrationRow> = one_per_decision(rows).into_iter().filter(|r| r.settled.is_some()).collect();
    let level = decisions.first()?.settled_confidence?;
    let done = decisions.iter().filter(|r| r.settled == Some(true)).count();
    let open: Vec<Option<f64>> =
        decisions.iter().filter(|r| r.settled == Some(false)).map(|r| r.episodes_to_settle).collect();
    let rest = match (open.is_empty(), open.iter().flatten().copied().reduce(f64::max)) {
        (true, _) => String::new(),
        (false, Some(most)) if open.iter().all(Option::is_some) => {
            format!("; the others need up to about {most:.0} more fault-free episodes")
        }
        (false, _) => "; some cannot be settled by more episodes (the rate seen at λ* or at the λ below it is on the wrong side of the target)".into(),
    };
    Some(format!(
        "  settled at every look (confidence sequences, each at {:.2} %, the α shared by the {} λ*): {done} of {}{rest}",
        level * 100.0,
        decisions.len(),
        decisions.len()
    ))
}

/// The h a printed headline shows when a study evaluates more than five.
pub const HEADLINE_H: [u32; 5] = [1, 2, 3, 5, 10];

/// The h a headline table or figure shows of the evaluated `all` (sorted,
/// distinct): all where there are at most five, else those of
/// [`HEADLINE_H`] evaluated (or, where fewer than two of those are, five
/// spread over the evaluated h).
pub fn shown_h<T: Copy + PartialEq + From<u32>>(all: &[T]) -> Vec<T> {
    if all.len() <= HEADLINE_H.len() {
        return all.to_vec();
    }
    let headline: Vec<T> = all.iter().copied().filter(|&h| HEADLINE_H.iter().any(|&x| T::from(x) == h)).collect();
    if headline.len() >= 2 {
        return headline;
    }
    let n = HEADLINE_H.len();
    let mut out: Vec<T> = (0..n).map(|i| all[i * (all.len() - 1) / (n - 1)]).collect();
    out.dedup();
    out
}

/// What a table or figure showing `shown` of the evaluated h `all` says
/// about the rest.
pub fn h_remark<T: std::fmt::Display>(shown: &[T], all: &[T]) -> Option<String> {
    (shown.len() < all.len()).then(|| {
        let list: Vec<String> = shown.iter().map(|h| h.to_string()).collect();
        format!("h = {} shown of {} evaluated", list.join(", "), all.len())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 5 false alarms in an hour at λ*, 40 at the λ below, target 20 per
    /// hour: not settled yet; the episodes it names settle it when the
    /// counts grow in proportion, and a tenth fewer do not.
    #[test]
    fn the_episodes_to_settle_are_the_least_that_settle_it() {
        let target = Target::PerHour(20.0);
        let d = Decision { rows: 0..1, star: (5.0, 100.0, 1.0), below: Some((40.0, 100.0, 1.0)) };
        assert!(!settled(target, d.star, d.below, 0.95, 1.0));
        let more = episodes_to_settle(target, &d, 0.95).unwrap();
        let scale = |e: f64| (100.0 + e) / 100.0;
        assert!(settled(target, d.star, d.below, 0.95, scale(more)), "{more}");
        assert!(!settled(target, d.star, d.below, 0.95, scale(0.9 * more)), "{more}");
        // The point estimate above the target: more episodes cannot settle it.
        let wrong = Decision { rows: 0..1, star: (30.0, 100.0, 1.0), below: None };
        assert_eq!(episodes_to_settle(target, &wrong, 0.95), None);
    }
}
