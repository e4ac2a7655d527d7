//! A `trade-off` question: per group, λ*(h) for each target and detection
//! at it, rows h, one column per target (and faulty case) — the matched
//! false-alarm figure in numbers.

use polars::prelude::*;

use super::CONFIDENCE;
use crate::model::evaluate::Target;
use crate::results::calibrate::{CalibrationRow, calibrate_table_sharing, group_fields};
use crate::results::table::distinct;
use crate::results::text::{self, heading, num, wrap};

/// A target as a column name says it: `fa_per_hour=10`, `fap=0.01`.
fn target_label(t: Target) -> String {
    match t {
        Target::PerHour(v) => format!("fa_per_hour={}", crate::study::number_label(v)),
        Target::PerEpisode(v) => format!("fap={}", crate::study::number_label(v)),
    }
}

/// A row of the answer: the group's fields, the rule and h.
type Key = (Vec<(String, String)>, String, Option<u32>);

pub(super) fn answer(det: &DataFrame, targets: &[Target], half_width: Option<f64>) -> anyhow::Result<super::Answered> {
    let fields = group_fields(det)?;
    // The sequences' α shared by the targets too (λ* is at the confidence).
    let share = super::share_per_target(targets.len(), half_width);
    let per_target: Vec<Vec<CalibrationRow>> = targets
        .iter()
        .map(|&t| calibrate_table_sharing(det, t, CONFIDENCE, share).map(|r| r.0))
        .collect::<anyhow::Result<_>>()?;
    // The rows of the answer: (group, rule, h), in the first target's order.
    let keys: Vec<Key> = distinct(per_target.iter().flatten().map(|r| (r.group.clone(), r.rule.clone(), r.h)));
    let cases: Vec<String> = distinct(per_target.iter().flatten().filter_map(|r| r.fault_case.clone()));
    let find = |t: usize, k: &Key, case: Option<&String>| {
        per_target[t].iter().find(|r| {
            r.group == k.0 && r.rule == k.1 && r.h == k.2 && (case.is_none() || r.fault_case.as_ref() == case)
        })
    };
    let mut cols: Vec<Column> = Vec::new();
    for (g, f) in fields.iter().enumerate() {
        cols.push(Column::new(f.as_str().into(), keys.iter().map(|k| k.0[g].1.clone()).collect::<Vec<_>>()));
    }
    cols.push(Column::new("rule".into(), keys.iter().map(|k| k.1.clone()).collect::<Vec<_>>()));
    cols.push(Column::new("h".into(), keys.iter().map(|k| k.2).collect::<Vec<_>>()));
    for (ti, &t) in targets.iter().enumerate() {
        let label = target_label(t);
        let lam: Vec<Option<f64>> = keys.iter().map(|k| find(ti, k, None).and_then(|r| r.lambda_star)).collect();
        cols.push(Column::new(format!("lambda_star@{label}").into(), lam));
        for case in &cases {
            let det: Vec<Option<f64>> =
                keys.iter().map(|k| find(ti, k, Some(case)).and_then(|r| r.detection[0])).collect();
            cols.push(Column::new(format!("detection_prob@{label}@{case}").into(), det));
        }
    }
    let table = DataFrame::new(keys.len(), cols)?;
    // Printed: per group, a heading and its h rows.
    let mut lines = wrap(
        &format!(
            "  λ* per target (one-sided {:.0} % bound) and P(detect) at it per fault case; rows h",
            CONFIDENCE * 100.0
        ),
        4,
    );
    let mut header: Vec<String> = vec!["h".into()];
    for &t in targets {
        let short = match t {
            Target::PerHour(v) => format!("{}/h", crate::study::number_label(v)),
            Target::PerEpisode(v) => format!("P {}", crate::study::number_label(v)),
        };
        header.push(format!("λ* {short}"));
        header.extend(cases.iter().map(|c| format!("{c} {short}")));
    }
    let groups = distinct(keys.iter().map(|k| (&k.0, &k.1)));
    for (group, rule) in groups {
        let name =
            if group.is_empty() { format!("every cell ({rule})") } else { format!("{} ({rule})", heading(group)) };
        lines.extend(wrap(&format!("  {name}"), 4));
        let hdr: Vec<&str> = header.iter().map(String::as_str).collect();
        let mut t = text::Table::new(&hdr);
        for k in keys.iter().filter(|k| &k.0 == group && &k.1 == rule) {
            let mut row = vec![k.2.map_or("-".into(), |h| h.to_string())];
            for ti in 0..targets.len() {
                row.push(find(ti, k, None).and_then(|r| r.lambda_star).map_or("-".into(), crate::study::number_label));
                for case in &cases {
                    row.push(num(find(ti, k, Some(case)).and_then(|r| r.detection[0]), 3));
                }
            }
            t.row(row);
        }
        lines.extend(t.lines(4));
    }
    let mut decisions = super::Decisions::of_calibration(per_target.iter().flatten());
    if let Some(w) = half_width {
        let rows: Vec<CalibrationRow> = per_target.into_iter().flatten().collect();
        let detection = super::DetectionDecisions::of(&rows, w, share);
        lines.push(detection.line(w));
        decisions.absorb(detection.into_decisions());
    }
    Ok((table, lines, Some(decisions)))
}
