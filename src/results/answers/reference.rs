//! A `calibrate` question with `on`: λ*(h) fixed on the reference group
//! `on` names (the nominal arm, say), and every group read at that
//! threshold (docs/MODEL.md §11.7): its false alarms with an exact
//! interval, their ratio to the reference's (conditional binomial), whether
//! the target holds there, and detection at it.

use polars::prelude::*;

use super::CONFIDENCE;
use crate::model::evaluate::Target;
use crate::results::calibrate::{self, Table, calibrate_table, group_fields, read_table};
use crate::results::stats::{clopper_pearson, garwood, poisson_ratio_interval};
use crate::results::table::distinct;
use crate::results::text::{self, heading, with_interval, wrap};
use crate::study::questions::Conditions;

/// One row of the answer: a group, target and h, and one faulty case.
struct Row {
    target: Target,
    group: Vec<(String, String)>,
    rule: String,
    h: Option<u32>,
    /// The reference's λ*(h), at which this group is read, and the group's own.
    lambda_star: Option<f64>,
    own_lambda_star: Option<f64>,
    fault_case: Option<String>,
    n_false_alarm: Option<f64>,
    hours: Option<f64>,
    per_hour: [Option<f64>; 3],
    prob: [Option<f64>; 3],
    ratio: [Option<f64>; 3],
    verdict: &'static str,
    detection: [Option<f64>; 3],
    excess: [Option<f64>; 3],
    note: String,
}

/// A group: its field values and rule.
type Group = (Vec<String>, String);

/// Whether two labels name one value (as text, or as equal numbers).
fn same(a: &str, b: &str) -> bool {
    a == b || matches!((a.parse::<f64>(), b.parse::<f64>()), (Ok(x), Ok(y)) if x == y)
}

pub(super) fn answer(det: &DataFrame, targets: &[Target], on: &Conditions) -> anyhow::Result<(DataFrame, Vec<String>)> {
    let fields = group_fields(det)?;
    for (f, _) in on {
        if !fields.contains(f) {
            anyhow::bail!(
                "`{f}` does not tell groups apart in this folder's detection table: its groups differ in {}",
                if fields.is_empty() { "nothing (one group)".to_string() } else { fields.join(", ") }
            );
        }
    }
    let t = read_table(det, &fields)?;
    let key = |i: usize| -> Group {
        (fields.iter().map(|f| t.str(f, i).unwrap_or("").to_string()).collect(), t.str("rule", i).unwrap_or("").into())
    };
    let groups: Vec<Group> = distinct((0..t.n).map(key).filter(|g| g.1 != "classifier"));
    let mut rows = Vec::new();
    for &target in targets {
        let (cal, _) = calibrate_table(det, target, CONFIDENCE)?;
        let own = |g: &Group, h: Option<u32>| {
            cal.iter()
                .find(|r| r.rule == g.1 && r.h == h && r.group.iter().map(|(_, v)| v).eq(g.0.iter()))
                .and_then(|r| r.lambda_star)
        };
        for g in &groups {
            let reference = reference_of(g, &groups, &fields, on)?;
            let at = Reading { t: &t, key: &key, rule: &g.1 };
            for h in at.free_hs(g) {
                let lambda = own(&reference, h);
                let mut base = at.read(target, g, &reference, h, lambda);
                base.group = fields.iter().cloned().zip(g.0.iter().cloned()).collect();
                base.own_lambda_star = own(g, h);
                if lambda.is_none() {
                    base.note = format!("the reference group has no λ* at this h for {target}");
                }
                let cases = at.faulty_cases(g);
                if cases.is_empty() {
                    rows.push(base);
                    continue;
                }
                for case in cases {
                    let mut row = base.clone_without_detection();
                    row.fault_case = Some(case.clone());
                    if let Some(i) = lambda.and_then(|l| at.row(g, Some(&case), h, l)) {
                        let get = |c: &str| t.num(c, i);
                        row.detection = [get("detection_prob"), get("detection_prob_lo"), get("detection_prob_hi")];
                        let ex = ["excess_detection_prob", "excess_detection_prob_lo", "excess_detection_prob_hi"];
                        row.excess = ex.map(get);
                    }
                    rows.push(row);
                }
            }
        }
    }
    Ok((frame(&rows, &fields)?, lines(&rows, on)))
}

/// The group `g` would be with `on`'s values: the reference it is read against.
fn reference_of(g: &Group, groups: &[Group], fields: &[String], on: &Conditions) -> anyhow::Result<Group> {
    let want: Vec<&str> = fields
        .iter()
        .zip(&g.0)
        .map(|(f, v)| on.iter().find(|(k, _)| k == f).map_or(v.as_str(), |(_, w)| w.as_str()))
        .collect();
    let found = groups.iter().find(|r| r.1 == g.1 && r.0.iter().zip(&want).all(|(a, b)| same(a, b)));
    found.cloned().ok_or_else(|| {
        let (f, w) = &on[0];
        let k = fields.iter().position(|x| x == f).expect("checked");
        let mut values: Vec<&str> = groups.iter().map(|r| r.0[k].as_str()).collect();
        values.dedup();
        anyhow::anyhow!(
            "no group has {} (for the {} cells with {}): `{f}` takes the values {}; the reference was {f} = {w}",
            heading(on),
            g.1,
            heading(&fields.iter().cloned().zip(g.0.iter().cloned()).collect::<Vec<_>>()),
            values.join(", ")
        )
    })
}

/// Reads rows of one rule's detection table.
struct Reading<'a, K: Fn(usize) -> Group> {
    t: &'a Table,
    key: &'a K,
    rule: &'a str,
}

impl<K: Fn(usize) -> Group> Reading<'_, K> {
    /// The threshold column of the rule.
    fn thr(&self) -> &'static str {
        if self.rule == "cusum" { "cusum_threshold" } else { "lambda" }
    }

    fn h(&self, i: usize) -> Option<u32> {
        self.t.num("h", i).map(|h| h as u32)
    }

    /// The h of the group's fault-free rows, sorted.
    fn free_hs(&self, g: &Group) -> Vec<Option<u32>> {
        let mut hs: Vec<Option<u32>> = (0..self.t.n)
            .filter(|&i| (self.key)(i) == *g && self.t.str("fault_type", i) == Some("none"))
            .map(|i| self.h(i))
            .collect();
        hs.sort();
        hs.dedup();
        hs
    }

    fn faulty_cases(&self, g: &Group) -> Vec<String> {
        let mut cases: Vec<String> = Vec::new();
        for i in (0..self.t.n).filter(|&i| (self.key)(i) == *g && self.t.str("fault_type", i) != Some("none")) {
            if let Some(c) = self.t.str("case", i).filter(|c| !cases.iter().any(|x| x == c)) {
                cases.push(c.to_string());
            }
        }
        cases
    }

    /// The row of group `g` (its fault-free cell, or `case`) at (h, threshold).
    fn row(&self, g: &Group, case: Option<&str>, h: Option<u32>, threshold: f64) -> Option<usize> {
        (0..self.t.n).find(|&i| {
            (self.key)(i) == *g
                && match case {
                    None => self.t.str("fault_type", i) == Some("none"),
                    Some(c) => self.t.str("case", i) == Some(c),
                }
                && self.h(i) == h
                && self.t.num(self.thr(), i) == Some(threshold)
        })
    }

    /// Group `g`'s false alarms at the reference's λ*, against the reference's.
    fn read(&self, target: Target, g: &Group, reference: &Group, h: Option<u32>, lambda: Option<f64>) -> Row {
        let mut row = Row {
            target,
            group: Vec::new(),
            rule: g.1.clone(),
            h,
            lambda_star: lambda,
            own_lambda_star: None,
            fault_case: None,
            n_false_alarm: None,
            hours: None,
            per_hour: [None; 3],
            prob: [None; 3],
            ratio: [None; 3],
            verdict: "-",
            detection: [None; 3],
            excess: [None; 3],
            note: String::new(),
        };
        let Some(l) = lambda else { return row };
        let counts = |i: usize| {
            let n = |c: &str| self.t.num(c, i).unwrap_or(0.0);
            (n("n_false_alarm"), n("fault_free_exposure_hours"), n("n_runs"))
        };
        let Some(i) = self.row(g, None, h, l) else {
            row.note = "this group has no fault-free cell at the reference's λ*".into();
            return row;
        };
        let (x, hours, n) = counts(i);
        let finite = |v: f64| v.is_finite().then_some(v);
        let (lo, hi) = garwood(x, hours, CONFIDENCE);
        row.n_false_alarm = Some(x);
        row.hours = Some(hours);
        row.per_hour = [(hours > 0.0).then(|| x / hours), finite(lo), finite(hi)];
        let (plo, phi) = clopper_pearson(x, n, CONFIDENCE);
        row.prob = [(n > 0.0).then(|| x / n), finite(plo), finite(phi)];
        row.verdict = verdict(target, x, n, hours);
        if g == reference {
            row.ratio = [Some(1.0), Some(1.0), Some(1.0)];
        } else if let Some(j) = self.row(reference, None, h, l) {
            let (xr, tr, _) = counts(j);
            let (lo, hi) = poisson_ratio_interval(x, hours, xr, tr, CONFIDENCE);
            let point = (xr > 0.0 && hours > 0.0).then(|| (x / hours) / (xr / tr));
            row.ratio = [point, finite(lo), (hi.is_finite() || hi == f64::INFINITY).then_some(hi)];
        }
        row
    }
}

impl Row {
    fn clone_without_detection(&self) -> Row {
        Row { group: self.group.clone(), rule: self.rule.clone(), note: self.note.clone(), fault_case: None, ..*self }
    }
}

/// Whether the target holds at this group: "holds" where the one-sided
/// upper bound meets it, "exceeds" where the one-sided lower bound is above
/// it, "unsettled" between (both bounds at [`CONFIDENCE`]).
fn verdict(target: Target, x: f64, n: f64, hours: f64) -> &'static str {
    let two_sided = 2.0 * CONFIDENCE - 1.0;
    let (lo, hi) = match target {
        Target::PerHour(_) => garwood(x, hours, two_sided),
        Target::PerEpisode(_) => clopper_pearson(x, n, two_sided),
    };
    if hi <= target.value() {
        "holds"
    } else if lo > target.value() {
        "exceeds"
    } else {
        "unsettled"
    }
}

/// A value of a row with its interval.
type Triple = fn(&Row) -> [Option<f64>; 3];

fn frame(rows: &[Row], fields: &[String]) -> anyhow::Result<DataFrame> {
    let mut cols = calibrate::target_columns(rows.iter().map(|r| (r.target, r.group.as_slice())), fields);
    cols.push(Column::new("rule".into(), rows.iter().map(|r| r.rule.clone()).collect::<Vec<_>>()));
    cols.push(Column::new("h".into(), rows.iter().map(|r| r.h).collect::<Vec<_>>()));
    let f = |name: &str, get: &dyn Fn(&Row) -> Option<f64>| {
        Column::new(name.into(), rows.iter().map(get).collect::<Vec<_>>())
    };
    cols.push(f("lambda_star", &|r| r.lambda_star));
    cols.push(f("own_lambda_star", &|r| r.own_lambda_star));
    cols.push(Column::new("fault_case".into(), rows.iter().map(|r| r.fault_case.clone()).collect::<Vec<_>>()));
    cols.push(f("n_false_alarm", &|r| r.n_false_alarm));
    cols.push(f("fault_free_exposure_hours", &|r| r.hours));
    let triples: [(&str, Triple); 5] = [
        ("false_alarms_per_hour", |r| r.per_hour),
        ("false_alarm_prob", |r| r.prob),
        ("ratio_to_reference", |r| r.ratio),
        ("detection_prob", |r| r.detection),
        ("excess_detection_prob", |r| r.excess),
    ];
    for (name, get) in triples {
        for (k, suffix) in ["", "_lo", "_hi"].iter().enumerate() {
            cols.push(f(&format!("{name}{suffix}"), &|r| get(r)[k]));
        }
        if name == "ratio_to_reference" {
            cols.push(Column::new("verdict".into(), rows.iter().map(|r| r.verdict).collect::<Vec<_>>()));
        }
    }
    cols.push(Column::new("note".into(), rows.iter().map(|r| r.note.clone()).collect::<Vec<_>>()));
    cols.push(Column::new("confidence".into(), vec![CONFIDENCE; rows.len()]));
    Ok(DataFrame::new(rows.len(), cols)?)
}

/// The printed answer: per target and group a heading, one line per h
/// shown and faulty case.
fn lines(rows: &[Row], on: &Conditions) -> Vec<String> {
    let mut out = Vec::new();
    let mut hs: Vec<u32> = rows.iter().filter_map(|r| r.h).collect();
    hs.sort_unstable();
    hs.dedup();
    let shown = calibrate::shown_h(&hs);
    let targets = distinct(rows.iter().map(|r| r.target));
    for target in targets {
        let per_hour = matches!(target, Target::PerHour(_));
        out.extend(wrap(
            &format!(
                "  for {target}: λ* from {} (one-sided {:.0} % bound); false alarms at it with 95 % intervals, × the reference's, and whether the target holds there",
                heading(on),
                CONFIDENCE * 100.0
            ),
            4,
        ));
        let groups =
            distinct(rows.iter().filter(|r| r.target == target).map(|r| (r.group.as_slice(), r.rule.as_str())));
        for (group, rule) in groups {
            out.extend(wrap(&format!("  {} ({rule})", heading(group)), 4));
            let fa = if per_hour { "FA per hour" } else { "P(false alarm)" };
            let mut t = text::Table::new(&["h", "λ*", "own λ*", fa, "× reference", "target", "fault", "P(detect)"]);
            let of = rows.iter().filter(|r| r.target == target && r.group == group && r.rule == rule);
            for r in of.filter(|r| r.h.is_none_or(|h| shown.contains(&h))) {
                let label = |v: Option<f64>| v.map_or("-".to_string(), crate::study::number_label);
                let [m, lo, hi] = if per_hour { r.per_hour } else { r.prob };
                let d = if per_hour { 1 } else { 4 };
                t.row(vec![
                    r.h.map_or("-".into(), |h| h.to_string()),
                    label(r.lambda_star),
                    label(r.own_lambda_star),
                    with_interval(m, lo, hi, d),
                    with_interval(r.ratio[0], r.ratio[1], r.ratio[2], 2),
                    r.verdict.to_string(),
                    r.fault_case.clone().unwrap_or_else(|| "-".into()),
                    with_interval(r.detection[0], r.detection[1], r.detection[2], 3),
                ]);
            }
            out.extend(t.lines(4));
        }
    }
    if let Some(remark) = calibrate::h_remark(&shown, &hs) {
        out.push(format!("  ({remark}; the answer file has every h)"));
    }
    out
}
