//! Paired comparisons of two sets of cells (`scara-mc compare`): with common
//! random numbers replicate r of cell A and of cell B met the same plant,
//! fault and noise, so each column is compared replicate by replicate.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context as _, bail};
use polars::prelude::*;

use super::ledger::{self, Check, Inputs};
use super::stats::{mcnemar_exact, paired_t, wilcoxon_p};
use super::table::{f64_column, read_parquet, write_csv};
use crate::model::rng::Stream;

/// The columns compared when none are named.
pub const DEFAULT_COLUMNS: [&str; 7] = [
    "rms_err_post_xyz",
    "max_err_post_xyz",
    "rms_meas_err_post_xyz",
    "tau_tv_q1",
    "tau_rms_q1",
    "false_alarm",
    "detected",
];

/// `field=value` conditions, all of which a row must meet.
#[derive(Clone, Debug, PartialEq)]
pub struct Filter(pub Vec<(String, String)>);

impl std::str::FromStr for Filter {
    type Err = String;
    fn from_str(s: &str) -> Result<Filter, String> {
        let parts = s.split(',').map(|c| {
            let (k, v) = c.split_once('=').ok_or(format!("`{c}`: a condition is FIELD=VALUE"))?;
            Ok((k.trim().to_string(), v.trim().to_string()))
        });
        Ok(Filter(parts.collect::<Result<_, String>>()?))
    }
}

impl std::fmt::Display for Filter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s: Vec<String> = self.0.iter().map(|(k, v)| format!("{k}={v}")).collect();
        write!(f, "{}", s.join(","))
    }
}

/// A column's values as text, the way a filter or `--by` names them.
fn labels(df: &DataFrame, name: &str) -> anyhow::Result<Vec<String>> {
    let c = runs_column(df, name)?;
    let s = c.cast(&DataType::String)?;
    Ok(s.str()?.iter().map(|v| v.unwrap_or("null").to_string()).collect())
}

/// A column of runs.parquet, or a refusal that lists the columns there are.
fn runs_column<'a>(df: &'a DataFrame, name: &str) -> anyhow::Result<&'a Column> {
    df.column(name).map_err(|_| {
        let names: Vec<String> = df.get_column_names().iter().map(|n| n.to_string()).collect();
        anyhow::anyhow!("runs.parquet has no column `{name}`; it has: {}", names.join(", "))
    })
}

/// Why a side's filter matched no run: the first condition no run meets,
/// with the values its field takes.
fn why_none(df: &DataFrame, side: &str, filter: &Filter) -> anyhow::Error {
    for (field, want) in &filter.0 {
        let Ok(values) = labels(df, field) else { continue };
        if matches(df, &Filter(vec![(field.clone(), want.clone())])).is_ok_and(|m| !m.contains(&true)) {
            let distinct: std::collections::BTreeSet<&String> = values.iter().collect();
            let shown: Vec<&str> = distinct.iter().take(20).map(|s| s.as_str()).collect();
            let more = if distinct.len() > 20 { format!(" and {} more", distinct.len() - 20) } else { String::new() };
            return anyhow::anyhow!(
                "no run matches {side} {filter}: `{field}` is never {want}; it takes the values {}{more}",
                shown.join(", ")
            );
        }
    }
    anyhow::anyhow!("no run matches {side} {filter}: each condition holds for some runs, but never all at once")
}

fn matches(df: &DataFrame, filter: &Filter) -> anyhow::Result<Vec<bool>> {
    let mut keep = vec![true; df.height()];
    for (field, want) in &filter.0 {
        let values = labels(df, field)?;
        let want_num = want.parse::<f64>().ok();
        for (k, v) in keep.iter_mut().zip(&values) {
            let same = v == want || want_num.is_some_and(|w| v.parse::<f64>().ok() == Some(w));
            *k &= same;
        }
    }
    Ok(keep)
}

/// One row of compare.csv.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    pub by: Vec<String>,
    pub column: String,
    pub n_pairs: usize,
    /// Pairs left out because the column is null in either run (a diverged
    /// run has no post-fault or torque columns).
    pub n_dropped: usize,
    /// Pairs in which either run diverged (counted whether or not dropped).
    pub n_diverged: usize,
    pub mean_diff: Option<f64>,
    pub mean_diff_lo: Option<f64>,
    pub mean_diff_hi: Option<f64>,
    pub p_ttest: Option<f64>,
    pub boot_lo: Option<f64>,
    pub boot_hi: Option<f64>,
    pub p_wilcoxon: Option<f64>,
    pub frac_b_lower: Option<f64>,
    /// Pairs with B = A exactly (a boolean that agrees, a run unaffected
    /// by the change): neither lower nor higher.
    pub frac_equal: Option<f64>,
    /// Boolean columns: the exact McNemar p-value on the discordant pairs.
    pub p_mcnemar: Option<f64>,
}

/// The 95 % percentile bootstrap interval of the mean of `d` (2,000
/// resamples from the counter generator, seed fixed: the same input gives
/// the same interval).
fn bootstrap(d: &[f64]) -> Option<(f64, f64)> {
    if d.len() < 2 {
        return None;
    }
    let mut s = Stream::new(0x626f_6f74, d.len() as u32);
    let mut means: Vec<f64> = (0..2000)
        .map(|_| (0..d.len()).map(|_| d[s.below(d.len() as u32) as usize]).sum::<f64>() / d.len() as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    // The 2.5 % and 97.5 % points, interpolated linearly (numpy's default).
    let at = |q: f64| {
        let pos = q * (means.len() - 1) as f64;
        let (i, f) = (pos.floor() as usize, pos.fract());
        means[i] + (means[(i + 1).min(means.len() - 1)] - means[i]) * f
    };
    Some((at(0.025), at(0.975)))
}

/// The file [`compare`] writes.
pub const COMPARE: &str = "compare.csv";

/// Compares every column of B against A over pairs (same `by` values, same
/// replicate) and writes `dir/compare.csv`; runs.parquet checked first.
pub fn compare(
    dir: &Path,
    a: &Filter,
    b: &Filter,
    by: &[String],
    columns: &[String],
) -> anyhow::Result<Vec<Comparison>> {
    compare_with(dir, a, b, by, columns, Check::Verify)
}

/// [`compare`], reading runs.parquet as `check` says.
pub fn compare_with(
    dir: &Path,
    a: &Filter,
    b: &Filter,
    by: &[String],
    columns: &[String],
    check: Check,
) -> anyhow::Result<Vec<Comparison>> {
    let mut inputs = Inputs::open(dir, &["runs.parquet"], check)?;
    let rows = ledger::guarded(dir, || compare_rows(dir, a, b, by, columns))?;
    inputs.record(&[dir.join(COMPARE)], "compare")?;
    Ok(rows)
}

fn compare_rows(
    dir: &Path,
    a: &Filter,
    b: &Filter,
    by: &[String],
    columns: &[String],
) -> anyhow::Result<Vec<Comparison>> {
    let runs =
        read_parquet(&dir.join("runs.parquet")).with_context(|| format!("reading {}/runs.parquet", dir.display()))?;
    let (in_a, in_b) = (matches(&runs, a)?, matches(&runs, b)?);
    for (side, filter, hits) in [("--a", a, &in_a), ("--b", b, &in_b)] {
        if !hits.contains(&true) {
            return Err(why_none(&runs, side, filter));
        }
    }
    for c in columns {
        runs_column(&runs, c)?;
    }
    if in_a.iter().zip(&in_b).any(|(&x, &y)| x && y) {
        bail!("a run matches both --a {a} and --b {b}: the two sides must be disjoint");
    }
    // Pairs are runs that met the same draws: equal rng keys (the replicate
    // under common random numbers; with independent cells nothing pairs).
    let replicate = labels(&runs, "rng_key")?;
    let by_values: Vec<Vec<String>> = by.iter().map(|f| labels(&runs, f)).collect::<anyhow::Result<_>>()?;
    let key = |i: usize| -> (Vec<String>, String) {
        (by_values.iter().map(|v| v[i].clone()).collect(), replicate[i].clone())
    };
    // (by values, replicate) → row in A; then the B rows that find a partner.
    let mut a_rows: BTreeMap<(Vec<String>, String), usize> = BTreeMap::new();
    for i in (0..runs.height()).filter(|&i| in_a[i]) {
        if a_rows.insert(key(i), i).is_some() {
            bail!(
                "--a {a} holds two runs of one replicate{}: add the field that tells them apart to --by",
                by_hint(by)
            );
        }
    }
    let mut groups: BTreeMap<Vec<String>, Vec<(usize, usize)>> = BTreeMap::new();
    let mut seen_b = std::collections::BTreeSet::new();
    for j in (0..runs.height()).filter(|&j| in_b[j]) {
        let k = key(j);
        if !seen_b.insert(k.clone()) {
            bail!(
                "--b {b} holds two runs of one replicate{}: add the field that tells them apart to --by",
                by_hint(by)
            );
        }
        if let Some(&i) = a_rows.get(&k) {
            groups.entry(k.0).or_default().push((i, j));
        }
    }
    if groups.is_empty() {
        bail!(
            "no run of --a {a} met the same draws as a run of --b {b} (a study with common_random_numbers = false has no pairs)"
        );
    }
    let diverged: Vec<bool> = runs.column("diverged")?.bool()?.iter().map(|v| v.unwrap_or(false)).collect();
    let mut out = Vec::new();
    for column in columns {
        let is_bool = matches!(runs.column(column).map(|c| c.dtype().clone()), Ok(DataType::Boolean));
        let values = anyhow::Context::with_context(f64_column(&runs, column), || format!("column `{column}`"))?;
        for (by_key, pairs) in &groups {
            let mut da = Vec::new();
            let mut dropped = 0;
            let mut xs = Vec::new();
            for &(i, j) in pairs {
                match (values[i], values[j]) {
                    (Some(x), Some(y)) => {
                        da.push(y - x);
                        xs.push((x, y));
                    }
                    _ => dropped += 1,
                }
            }
            let n_diverged = pairs.iter().filter(|&&(i, j)| diverged[i] || diverged[j]).count();
            let t = paired_t(&da, 0.95);
            let boot = bootstrap(&da);
            let (n01, n10) = (
                xs.iter().filter(|(x, y)| *x == 0.0 && *y == 1.0).count() as u64,
                xs.iter().filter(|(x, y)| *x == 1.0 && *y == 0.0).count() as u64,
            );
            out.push(Comparison {
                by: by_key.clone(),
                column: column.clone(),
                n_pairs: da.len(),
                n_dropped: dropped,
                n_diverged,
                mean_diff: (!da.is_empty()).then(|| da.iter().sum::<f64>() / da.len() as f64),
                mean_diff_lo: t.map(|t| t.lo),
                mean_diff_hi: t.map(|t| t.hi),
                p_ttest: t.map(|t| t.p).filter(|p| p.is_finite()),
                boot_lo: boot.map(|b| b.0),
                boot_hi: boot.map(|b| b.1),
                p_wilcoxon: wilcoxon_p(&da),
                frac_b_lower: (!da.is_empty())
                    .then(|| da.iter().filter(|&&d| d < 0.0).count() as f64 / da.len() as f64),
                frac_equal: (!da.is_empty()).then(|| da.iter().filter(|&&d| d == 0.0).count() as f64 / da.len() as f64),
                p_mcnemar: is_bool.then(|| mcnemar_exact(n01, n10)),
            });
        }
    }
    let mut table = frame(a, b, by, &out)?;
    write_csv(&mut table, &dir.join(COMPARE))?;
    Ok(out)
}

fn by_hint(by: &[String]) -> String {
    if by.is_empty() { String::new() } else { format!(" within --by {}", by.join(",")) }
}

/// compare.csv: a, b, the --by fields, then the statistics.
fn frame(a: &Filter, b: &Filter, by: &[String], rows: &[Comparison]) -> PolarsResult<DataFrame> {
    let n = rows.len();
    let mut cols =
        vec![Column::new("a".into(), vec![a.to_string(); n]), Column::new("b".into(), vec![b.to_string(); n])];
    for (k, f) in by.iter().enumerate() {
        cols.push(Column::new(f.as_str().into(), rows.iter().map(|r| r.by[k].clone()).collect::<Vec<_>>()));
    }
    let f = |name: &str, get: fn(&Comparison) -> Option<f64>| {
        Column::new(name.into(), rows.iter().map(get).collect::<Vec<_>>())
    };
    cols.push(Column::new("column".into(), rows.iter().map(|r| r.column.clone()).collect::<Vec<_>>()));
    cols.push(Column::new("n_pairs".into(), rows.iter().map(|r| r.n_pairs as u64).collect::<Vec<_>>()));
    cols.push(Column::new("n_dropped".into(), rows.iter().map(|r| r.n_dropped as u64).collect::<Vec<_>>()));
    cols.push(Column::new("n_diverged".into(), rows.iter().map(|r| r.n_diverged as u64).collect::<Vec<_>>()));
    cols.push(f("mean_diff", |r| r.mean_diff));
    cols.push(f("mean_diff_lo", |r| r.mean_diff_lo));
    cols.push(f("mean_diff_hi", |r| r.mean_diff_hi));
    cols.push(f("p_ttest", |r| r.p_ttest));
    cols.push(f("boot_lo", |r| r.boot_lo));
    cols.push(f("boot_hi", |r| r.boot_hi));
    cols.push(f("p_wilcoxon", |r| r.p_wilcoxon));
    cols.push(f("frac_b_lower", |r| r.frac_b_lower));
    cols.push(f("frac_equal", |r| r.frac_equal));
    cols.push(f("p_mcnemar", |r| r.p_mcnemar));
    DataFrame::new(n, cols)
}

/// The printed table: each column's differences in its own unit (mm, mrad,
/// N·m, s; booleans as a difference of probabilities), to the digits its
/// interval supports, with the pairs where B is lower and where B equals A.
pub fn format_rows(rows: &[Comparison], a: &Filter, b: &Filter) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "B = {b} against A = {a}: mean B − A over pairs, 95 % t and bootstrap intervals");
    let _ = writeln!(
        s,
        "{:<24} {:<22} {:>7} {:>6} {:>12} {:>25} {:>25} {:>9} {:>8} {:>8} {:>9}",
        "by",
        "column",
        "pairs",
        "unit",
        "mean B−A",
        "t interval",
        "bootstrap",
        "p Wilcox",
        "B lower",
        "B = A",
        "p McNemar"
    );
    for r in rows {
        let shown = super::units::shown(&r.column);
        let width = match (r.mean_diff_lo, r.mean_diff_hi) {
            (Some(lo), Some(hi)) => (hi - lo) * shown.scale,
            _ => r.mean_diff.map_or(f64::NAN, |m| m.abs() * shown.scale),
        };
        let d = super::units::decimals_for(width);
        let num = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{:.d$}", x * shown.scale));
        let p = |v: Option<f64>| {
            v.map_or("-".to_string(), |x| if x < 1e-4 { format!("{x:.1e}") } else { format!("{x:.4}") })
        };
        let share = |v: Option<f64>| v.map_or("-".to_string(), |f| format!("{f:.3}"));
        let _ = writeln!(
            s,
            "{:<24} {:<22} {:>7} {:>6} {:>12} {:>25} {:>25} {:>9} {:>8} {:>8} {:>9}",
            r.by.join(","),
            r.column,
            r.n_pairs,
            if shown.unit.is_empty() { "-" } else { shown.unit },
            num(r.mean_diff),
            format!("[{}, {}]", num(r.mean_diff_lo), num(r.mean_diff_hi)),
            format!("[{}, {}]", num(r.boot_lo), num(r.boot_hi)),
            p(r.p_wilcoxon),
            share(r.frac_b_lower),
            share(r.frac_equal),
            p(r.p_mcnemar)
        );
        if r.n_dropped > 0 || r.n_diverged > 0 {
            let _ = writeln!(
                s,
                "{:<24} {:<22} ({} pairs with a diverged run; {} left out for a null value)",
                "", "", r.n_diverged, r.n_dropped
            );
        }
    }
    let _ = writeln!(
        s,
        "B lower and B = A are shares of the pairs; the rest have B higher. Booleans: B − A is a difference of probabilities."
    );
    s
}
