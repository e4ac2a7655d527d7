//! A `compare` question's answer: `scara-mc compare`'s paired comparison,
//! loss of control first among its columns, and its decisions (docs/MODEL.md
//! §11.7): for each 0/1 column and group (and each column with a stated
//! `range`), whether the sign of B − A is settled on an anytime-valid
//! sequence, or its width within the question's `resolution`. The
//! question's decisions share the error budget (Bonferroni: each sequence
//! at 1 − 0.05/D for D decisions), so that all of them hold together at
//! 95 % however often the answer was looked at.

use std::path::Path;

use polars::prelude::*;

use super::CONFIDENCE;
use super::{Decisions, Unsettled};
use crate::results::compare::{self, Comparison, Filter, SEQUENCE_PLANNED_PAIRS};
use crate::results::stats::{least_scale, normal_mixture_cs};
use crate::study::questions::{Conditions, Resolution};

/// The range of B − A for a 0/1 column: [−1, 1].
const RANGE: f64 = 2.0;

/// The most decisions named as unsettled in the printed answer.
const NAMED: usize = 5;

/// One decision: B − A of a 0/1 column, or one with a stated range, in one group.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// The normal-mixture sequence at the question's Bonferroni level.
    pub cs: (f64, f64),
    pub settled: bool,
    /// Pairs more, at the mean seen, that would settle it: 0 when settled;
    /// None where none would (a mean of 0 and no resolution).
    pub pairs_to_settle: Option<f64>,
}

/// The paired comparison with its decisions: compare.csv's columns, then
/// `settle_cs_lo`, `settle_cs_hi`, `settled`, `pairs_to_settle` and
/// `settle_confidence`.
pub fn answer(
    dir: &Path,
    (a, b): (&Conditions, &Conditions),
    by: &[String],
    columns: &[String],
    (resolution, ranges): (&Resolution, &[(String, f64)]),
) -> anyhow::Result<super::Answered> {
    if let Some(n) = crate::results::table::RunColumns::sample(dir) {
        anyhow::bail!(
            "{}'s runs.parquet keeps only each cell's first {n} replicates ([output] runs = {{ sample = {n} }}): a compare question's answer would be the sample's, not the study's; run the study with runs = true",
            dir.display()
        );
    }
    let (fa, fb) = (Filter(a.to_vec()), Filter(b.to_vec()));
    let columns = match columns.is_empty() {
        true => compare::DEFAULT_COLUMNS.iter().map(|c| c.to_string()).collect(),
        false => compare::with_loss_of_control(columns),
    };
    let runs = compare::read_runs(dir, &fa, &fb, by, &columns)?;
    let rows = compare::compare_runs(&runs, &fa, &fb, by, &columns)?;
    let (decided, level) = decisions(&rows, resolution, ranges)?;
    let mut table = compare::frame(&fa, &fb, by, &rows)?;
    let f = |name: &str, v: &dyn Fn(&Decision) -> f64| {
        Column::new(name.into(), decided.iter().map(|d| d.as_ref().map(v)).collect::<Vec<_>>())
    };
    table.hstack_mut(&[
        f("settle_cs_lo", &|d| d.cs.0),
        f("settle_cs_hi", &|d| d.cs.1),
        Column::new("settled".into(), decided.iter().map(|d| d.map(|d| d.settled)).collect::<Vec<_>>()),
        Column::new(
            "pairs_to_settle".into(),
            decided.iter().map(|d| d.and_then(|d| d.pairs_to_settle)).collect::<Vec<_>>(),
        ),
        Column::new("settle_confidence".into(), decided.iter().map(|d| d.map(|_| level)).collect::<Vec<_>>()),
    ])?;
    let shown = compare::format_rows(&rows, &fa, &fb, by, Some(compare::PRINTED_LINES));
    let mut lines: Vec<String> = shown.lines().map(str::to_string).collect();
    let decisions = counted(&rows, &decided, by);
    lines.extend(decision_lines(&decisions, level));
    Ok((table, lines, Some(decisions)))
}

/// Each row's decision (None for a column of no known or stated range, or
/// without pairs) and the level of every sequence, 1 − (1 − C)/D.
pub fn decisions(
    rows: &[Comparison],
    resolution: &Resolution,
    ranges: &[(String, f64)],
) -> anyhow::Result<(Vec<Option<Decision>>, f64)> {
    let bounded = |r: &Comparison| r.mean_diff_cs_lo.is_some();
    let stated = |column: &str| ranges.iter().find(|(c, _)| c == column).map(|c| c.1);
    for (column, w) in ranges {
        match rows.iter().find(|r| &r.column == column) {
            None => anyhow::bail!("`range` names `{column}`, which the comparison does not read"),
            Some(r) if bounded(r) => anyhow::bail!("`range` names `{column}`, a 0/1 column, whose range is known"),
            Some(_) => {}
        }
        // A range the differences seen do not fit is no range: its
        // sequence would not hold.
        if let Some(r) = rows.iter().find(|r| &r.column == column && r.diff_spread.is_some_and(|s| s > *w)) {
            anyhow::bail!(
                "`range` gives `{column}` a width of {w}, but its differences B − A{} span {}: the stated range does \
                 not hold, so no sequence on it is valid (state a width that every difference fits)",
                if r.by.is_empty() { String::new() } else { format!(" at {}", r.by.join(", ")) },
                r.diff_spread.unwrap_or_default()
            );
        }
    }
    for (column, _) in &resolution.by_column {
        match rows.iter().find(|r| &r.column == column) {
            None => anyhow::bail!("`resolution` names `{column}`, which the comparison does not read"),
            Some(r) if !bounded(r) && stated(column).is_none() && r.n_pairs > 0 => anyhow::bail!(
                "`resolution` names `{column}`, whose range is not known, so it has no anytime-valid sequence \
                 (a resolution applies to 0/1 columns and to those given a `range`)"
            ),
            Some(_) => {}
        }
    }
    // Each row's range: 2 for a 0/1 column (whose sums are whole), the
    // stated width for another.
    let range_of = |r: &Comparison| match bounded(r) {
        true => Some((RANGE, true)),
        false => stated(&r.column).filter(|_| r.n_pairs > 0).map(|w| (w, false)),
    };
    let d = rows.iter().filter(|r| range_of(r).is_some()).count().max(1);
    let level = 1.0 - (1.0 - CONFIDENCE) / d as f64;
    let decided = rows
        .iter()
        .map(|r| {
            let range = range_of(r)?;
            let mean = r.mean_diff?;
            Some(decide(mean, r.n_pairs as u64, level, resolution.of(&r.column), range))
        })
        .collect();
    Ok((decided, level))
}

/// The decision on `n` pairs of mean difference `mean`, each difference in
/// an interval of width `range` (for a 0/1 column, `whole`: a sum of whole
/// differences, so taken as the nearest whole number).
fn decide(mean: f64, n: u64, level: f64, resolution: Option<f64>, (range, whole): (f64, bool)) -> Decision {
    let sum = |n: u64| if whole { (mean * n as f64).round() } else { mean * n as f64 };
    let cs_at = |n: u64| normal_mixture_cs(sum(n), n, range, level, SEQUENCE_PLANNED_PAIRS);
    let settles = |(lo, hi): (f64, f64)| lo > 0.0 || hi < 0.0 || resolution.is_some_and(|r| (hi - lo) / 2.0 <= r);
    let cs = cs_at(n);
    let settled = settles(cs);
    let scaled = |m: f64| (n as f64 * m).ceil();
    let pairs_to_settle = match settled {
        true => Some(0.0),
        false => least_scale(|m| settles(cs_at(scaled(m) as u64)), 1e9, 50).map(|m| scaled(m) - n as f64),
    };
    Decision { cs, settled, pairs_to_settle }
}

/// The decisions counted, each unsettled one in words (the column and
/// group, and the pairs it needs) with the factor on the pairs it needs.
fn counted(rows: &[Comparison], decided: &[Option<Decision>], by: &[String]) -> Decisions {
    let mut out = Decisions::default();
    for (r, d) in rows.iter().zip(decided) {
        let Some(d) = d else { continue };
        let group: Vec<String> = by.iter().zip(&r.by).map(|(k, v)| format!("{k} = {v}")).collect();
        let at = if group.is_empty() { String::new() } else { format!(" at {}", group.join(", ")) };
        let name = format!("{}{at}", r.column);
        let open = (!d.settled).then(|| {
            let more = match d.pairs_to_settle {
                Some(p) => format!("about {p:.0} more pairs"),
                None => "no difference seen, so no number of pairs settles its sign".into(),
            };
            let scale = d.pairs_to_settle.map(|p| 1.0 + p / r.n_pairs as f64);
            Unsettled { what: format!("{name}: {more}"), scale }
        });
        out.count(name, open);
    }
    out
}

/// The decisions as printed: how many are settled, at what level, and the
/// first unsettled ones.
fn decision_lines(d: &Decisions, level: f64) -> Vec<String> {
    if d.total == 0 {
        return vec![
            "anytime-valid: no 0/1 column or stated `range` to decide (the others' intervals are fixed-n)".into(),
        ];
    }
    let said = format!(
        "anytime-valid: {} of {} differences settled (0/1 columns and stated ranges; each sequence at {:.2} %, \
         Bonferroni over {}: all hold together at {:.0} %)",
        d.settled,
        d.total,
        100.0 * level,
        d.total,
        100.0 * CONFIDENCE
    );
    let mut lines = crate::results::text::wrap(&said, 2);
    lines.extend(d.open.iter().take(NAMED).map(|o| format!("  not settled: {}", o.what)));
    if d.open.len() > NAMED {
        lines.push(format!(
            "  and {} more not settled (the answer's csv: settled, pairs_to_settle)",
            d.open.len() - NAMED
        ));
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `pairs_to_settle` is the least number of further pairs, at the mean
    /// seen, after which the sequence excludes 0 (or is within the
    /// resolution): settled there, not one pair sooner.
    #[test]
    fn pairs_to_settle_are_the_fewest_that_settle() {
        let level = 1.0 - 0.05 / 3.0;
        let settles = |mean: f64, n: u64, r: Option<f64>| {
            let (lo, hi) = normal_mixture_cs((mean * n as f64).round(), n, 2.0, level, SEQUENCE_PLANNED_PAIRS);
            lo > 0.0 || hi < 0.0 || r.is_some_and(|r| (hi - lo) / 2.0 <= r)
        };
        for (mean, n, r) in [(0.1, 100, None), (-0.05, 400, None), (0.0, 50, Some(0.1)), (0.02, 1000, Some(0.05))] {
            let d = decide(mean, n, level, r, (RANGE, true));
            assert!(!d.settled, "{mean} on {n}");
            let k = d.pairs_to_settle.expect("a mean away from 0, or a resolution, settles") as u64;
            assert!(settles(mean, n + k, r), "{mean} on {n}: settled after {k} more");
            assert!(!settles(mean, n + k - 1, r), "{mean} on {n}: not after {} more", k - 1);
        }
        let d = decide(0.0, 100, level, None, (RANGE, true));
        assert_eq!((d.settled, d.pairs_to_settle), (false, None), "no difference: no number of pairs settles its sign");
        let d = decide(1.0, 40, level, None, (RANGE, true));
        assert_eq!((d.settled, d.pairs_to_settle), (true, Some(0.0)));
    }
}
