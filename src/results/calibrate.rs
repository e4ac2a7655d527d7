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
use crate::results::stats::{clopper_pearson, garwood};
use crate::results::table::{f64_column, read_parquet, write_csv};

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
    pub detection: [Option<f64>; 11],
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
struct Table {
    n: usize,
    strings: BTreeMap<String, Vec<Option<String>>>,
    numbers: BTreeMap<String, Vec<Option<f64>>>,
}

impl Table {
    fn str(&self, name: &str, i: usize) -> Option<&str> {
        self.strings[name][i].as_deref()
    }

    fn num(&self, name: &str, i: usize) -> Option<f64> {
        self.numbers[name][i]
    }
}

fn read_table(df: &DataFrame, group_fields: &[String]) -> anyhow::Result<Table> {
    let mut strings = BTreeMap::new();
    let mut numbers = BTreeMap::new();
    for name in group_fields.iter().map(String::as_str).chain(["case", "rule", "fault_type"]) {
        let s = df.column(name)?.cast(&DataType::String)?;
        strings.insert(name.to_string(), s.str()?.iter().map(|v| v.map(str::to_string)).collect());
    }
    let mut nums: Vec<&str> =
        vec!["h", "lambda", "cusum_threshold", "n_runs", "n_false_alarm", "fault_free_exposure_hours"];
    nums.extend(["false_alarms_per_hour", "false_alarm_prob"]);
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
    let point = match target {
        Target::PerHour(_) => x / hours,
        Target::PerEpisode(_) => x / n,
    };
    if !(point < target.value()) {
        return None;
    }
    let ok = |m: f64| upper(target, x * m, n * m, hours * m, confidence) <= target.value();
    let mut hi = 2.0;
    while !ok(hi) {
        hi *= 2.0;
        if hi > 1e12 {
            return None;
        }
    }
    let mut lo = 1.0;
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if ok(mid) { hi = mid } else { lo = mid }
    }
    Some((n * hi - n).ceil())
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
    let mut rows = Vec::new();
    let mut group_fields = Vec::new();
    for &target in targets {
        let (mut r, g) = calibrate_table(&df, target, confidence)?;
        rows.append(&mut r);
        group_fields = g;
    }
    write_rows(&rows, &group_fields, &dir.join(CALIBRATION))?;
    Ok(rows)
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
            let bound = |i: usize| {
                let x = t.num("n_false_alarm", i).unwrap_or(0.0);
                let n = t.num("n_runs", i).unwrap_or(0.0);
                let hours = t.num("fault_free_exposure_hours", i).unwrap_or(0.0);
                upper(target, x, n, hours, confidence)
            };
            let star = cands.iter().copied().find(|&i| bound(i) <= target.value());
            let mut note = String::new();
            if star.is_none()
                && let Some(&last) = cands.last()
            {
                let x = t.num("n_false_alarm", last).unwrap_or(0.0);
                let n = t.num("n_runs", last).unwrap_or(0.0);
                let hours = t.num("fault_free_exposure_hours", last).unwrap_or(0.0);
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
                let x = t.num("n_false_alarm", i).unwrap_or(0.0);
                let hours = t.num("fault_free_exposure_hours", i).unwrap_or(0.0);
                let n = t.num("n_runs", i).unwrap_or(0.0);
                (garwood(x, hours, two_sided).1, clopper_pearson(x, n, two_sided).1)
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
                detection: [None; 11],
                note,
            };
            let faulty_cases: std::collections::BTreeSet<&str> =
                faulty.iter().filter_map(|&i| t.str("case", i)).collect();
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
                }
                rows.push(row);
            }
        }
    }
    Ok((rows, group_fields))
}

fn write_rows(rows: &[CalibrationRow], group_fields: &[String], path: &Path) -> anyhow::Result<()> {
    let (kind, value): (Vec<&str>, Vec<f64>) = rows
        .iter()
        .map(|r| match r.target {
            Target::PerHour(v) => ("fa_per_hour", v),
            Target::PerEpisode(v) => ("fap", v),
        })
        .unzip();
    let mut cols: Vec<Column> = vec![Column::new("target".into(), kind), Column::new("target_value".into(), value)];
    for (g, name) in group_fields.iter().enumerate() {
        cols.push(Column::new(name.as_str().into(), rows.iter().map(|r| r.group[g].1.clone()).collect::<Vec<_>>()));
    }
    cols.push(Column::new("rule".into(), rows.iter().map(|r| r.rule.clone()).collect::<Vec<_>>()));
    cols.push(Column::new("fault_case".into(), rows.iter().map(|r| r.fault_case.clone()).collect::<Vec<_>>()));
    cols.push(Column::new("fault_type".into(), rows.iter().map(|r| r.fault_type.clone()).collect::<Vec<_>>()));
    cols.push(Column::new("h".into(), rows.iter().map(|r| r.h).collect::<Vec<_>>()));
    let f = |name: &str, get: fn(&CalibrationRow) -> Option<f64>| {
        Column::new(name.into(), rows.iter().map(get).collect::<Vec<_>>())
    };
    cols.push(f("lambda_star", |r| r.lambda_star));
    cols.push(f("false_alarms_per_hour", |r| r.false_alarms_per_hour));
    cols.push(f("false_alarms_per_hour_hi", |r| r.false_alarms_per_hour_hi));
    cols.push(f("false_alarm_prob", |r| r.false_alarm_prob));
    cols.push(f("false_alarm_prob_hi", |r| r.false_alarm_prob_hi));
    for (j, name) in DETECTION_COLUMNS.iter().enumerate() {
        cols.push(Column::new((*name).into(), rows.iter().map(|r| r.detection[j]).collect::<Vec<_>>()));
    }
    cols.push(Column::new("note".into(), rows.iter().map(|r| r.note.clone()).collect::<Vec<_>>()));
    let mut df = DataFrame::new(rows.len(), cols)?;
    write_csv(&mut df, path)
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

/// The printed table: per target, one line per group, h and faulty case.
/// `all_h` false keeps the lines of [`shown_h`] (and says so);
/// calibration.csv holds every line.
pub fn format_rows(rows: &[CalibrationRow], confidence: f64, all_h: bool) -> String {
    let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
    let mut every_h: Vec<u32> = rows.iter().filter_map(|r| r.h).collect();
    every_h.sort_unstable();
    every_h.dedup();
    let hs = if all_h { every_h.clone() } else { shown_h(&every_h) };
    let shown = |r: &CalibrationRow| r.h.is_none_or(|h| hs.contains(&h));
    let mut targets: Vec<Target> = Vec::new();
    for r in rows {
        if !targets.contains(&r.target) {
            targets.push(r.target);
        }
    }
    let label = |r: &CalibrationRow| -> String {
        r.group.iter().map(|(k, v)| format!("{k}={v}")).chain([r.rule.clone()]).collect::<Vec<_>>().join(" ")
    };
    let w = rows.iter().map(|r| label(r).chars().count()).max().unwrap_or(0).max(5);
    let mut out = String::new();
    for target in targets {
        out += &format!(
            "λ*(h) for {target}: the smallest evaluated threshold whose one-sided {:.0} % upper bound meets it; at λ*, detection, excess in-time detection (over the fault-free alarms) and delay, with 95 % intervals\n",
            confidence * 100.0
        );
        out += &format!(
            "{:<w$} {:>4} {:>7} {:>8} {:<12} {:>21} {:>21} {:>21} {:>7}\n",
            "group", "h", "λ*", "FA/h hi", "fault", "P(detect)", "excess P(in time)", "mean delay s", "p95 s"
        );
        for r in rows.iter().filter(|r| r.target == target && shown(r)) {
            let d = &r.detection;
            let with = |m: Option<f64>, lo: Option<f64>, hi: Option<f64>| {
                if m.is_none() { "-".to_string() } else { format!("{} [{}, {}]", opt(m, 3), opt(lo, 3), opt(hi, 3)) }
            };
            out += &format!(
                "{:<w$} {:>4} {:>7} {:>8} {:<12} {:>21} {:>21} {:>21} {:>7}\n",
                label(r),
                r.h.map_or("-".into(), |h| h.to_string()),
                opt(r.lambda_star, 2),
                opt(r.false_alarms_per_hour_hi, 2),
                r.fault_case.clone().unwrap_or_else(|| "-".into()),
                with(d[0], d[1], d[2]),
                with(d[8], d[9], d[10]),
                with(d[3], d[4].map(|lo| lo.max(0.0)), d[5]), // a delay is positive
                opt(d[7], 3),
            );
            if !r.note.is_empty() {
                out += &format!("{:<w$} {:>4} {}\n", "", "", r.note);
            }
        }
    }
    if let Some(remark) = h_remark(&hs, &every_h) {
        out += &format!("({remark}; calibration.csv has every h)\n");
    }
    out
}
