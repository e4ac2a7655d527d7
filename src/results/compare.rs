//! Paired comparisons of two sets of cells (`scara-mc compare`): with common
//! random numbers replicate r of cell A and of cell B met the same plant,
//! fault and noise, so each column is compared replicate by replicate.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context as _, bail};
use polars::prelude::*;

use super::ledger::{self, Check, Inputs};
use super::stats::{mcnemar_exact, normal_mixture_cs, paired_t, wilcoxon_p};
use super::table::{f64_column, write_csv};
use crate::model::rng::Stream;

/// The columns compared when none are named.
pub const DEFAULT_COLUMNS: [&str; 8] = [
    LOSS_OF_CONTROL,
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
    runs_column(df, name)?;
    Ok(super::table::labels(df, name)?.into_iter().map(|v| v.unwrap_or_else(|| "null".into())).collect())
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
                "no run matches {side} {filter}: no run has {field} = {want}; `{field}` takes the values {}{more}",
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
    /// Of those, the pairs whose A run has no value (lost control, mostly),
    /// and whose B run has none (a pair may count on both sides).
    pub n_dropped_a: usize,
    pub n_dropped_b: usize,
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
    /// Boolean columns (B − A in [−1, 1]): the normal-mixture confidence
    /// sequence for the mean difference at 95 %, tuned to
    /// [`SEQUENCE_PLANNED_PAIRS`], valid however often the comparison was
    /// looked at as replicates were added; and whether it excludes 0 (the
    /// sign of B − A settled). None for other columns, whose range is not
    /// known.
    pub mean_diff_cs_lo: Option<f64>,
    pub mean_diff_cs_hi: Option<f64>,
    pub sign_settled: Option<bool>,
    /// The widest minus the narrowest difference seen (not in compare.csv):
    /// what a stated range must cover.
    pub diff_spread: Option<f64>,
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
    let runs = read_runs(dir, a, b, by, columns)?;
    let out = compare_runs(&runs, a, b, by, columns)?;
    let mut table = frame(a, b, by, &out)?;
    write_csv(&mut table, &dir.join(COMPARE))?;
    Ok(out)
}

/// The most lines `compare` prints unless asked for all.
pub const PRINTED_LINES: usize = 40;

/// The columns of DIR/runs.parquet a comparison reads, in the file's
/// order: the cell's identity (`case` to `rule`), the pairing key, the
/// sides' and `by` fields and the compared columns (a 10^7-run folder is
/// not read whole).
pub fn read_runs(dir: &Path, a: &Filter, b: &Filter, by: &[String], columns: &[String]) -> anyhow::Result<DataFrame> {
    if !crate::results::table::RunColumns::kept(dir) && dir.join(crate::results::folder::RUN_JSON).exists() {
        bail!(
            "{} keeps no runs.parquet (its study has [output] runs = false): a comparison pairs runs, so run the study with runs = true",
            dir.display()
        );
    }
    let path = dir.join("runs.parquet");
    let open = || std::fs::File::open(&path).with_context(|| format!("opening {}", path.display()));
    let schema = ParquetReader::new(open()?).schema()?;
    let names: Vec<String> = schema.iter_names().map(|n| n.to_string()).collect();
    let identity = match (names.iter().position(|n| n == "rng_key"), names.iter().position(|n| n == "rule")) {
        (Some(k), Some(r)) if k < r => &names[k..=r],
        _ => bail!("{} lacks the `rng_key` and `rule` columns of runs.parquet", path.display()),
    };
    let mut wanted: Vec<&str> = identity.iter().map(String::as_str).collect();
    wanted.push("diverged");
    wanted.extend(a.0.iter().chain(&b.0).map(|(f, _)| f.as_str()));
    wanted.extend(by.iter().map(String::as_str));
    let sources: Vec<String> = columns.iter().map(|c| source_column(c)).collect();
    wanted.extend(sources.iter().map(String::as_str));
    for w in &wanted {
        if !names.iter().any(|n| n == w) {
            bail!("runs.parquet has no column `{w}`; it has: {}", names.join(", "));
        }
    }
    let keep: Vec<String> = names.iter().filter(|n| wanted.contains(&n.as_str())).cloned().collect();
    Ok(ParquetReader::new(open()?).with_columns(Some(keep)).finish()?)
}

/// The runs.parquet column a compared column reads.
fn source_column(c: &str) -> String {
    if c == LOSS_OF_CONTROL { "diverged".to_string() } else { c.to_string() }
}

/// The name a comparison gives runs.parquet's `diverged`: a lost run is an
/// outcome compared like any other (MODEL.md §10.2).
pub const LOSS_OF_CONTROL: &str = "loss_of_control";

/// `columns` with [`LOSS_OF_CONTROL`] first where it is missing: every
/// comparison says whether one side loses control more often.
pub fn with_loss_of_control(columns: &[String]) -> Vec<String> {
    let mut out = vec![LOSS_OF_CONTROL.to_string()];
    out.extend(columns.iter().filter(|c| *c != LOSS_OF_CONTROL && *c != "diverged").cloned());
    out
}

/// One `by` group's values and its pairs of rows (A, B).
type Pairs = (Vec<String>, Vec<(usize, usize)>);

/// The pairs of A and B runs of `runs` (same `by` values, same draws),
/// grouped by their `by` values in numeric order where values are numbers.
fn pairs(runs: &DataFrame, a: &Filter, b: &Filter, by: &[String]) -> anyhow::Result<Vec<Pairs>> {
    let (in_a, in_b) = (matches(runs, a)?, matches(runs, b)?);
    for (side, filter, hits) in [("--a", a, &in_a), ("--b", b, &in_b)] {
        if !hits.contains(&true) {
            return Err(why_none(runs, side, filter));
        }
    }
    if in_a.iter().zip(&in_b).any(|(&x, &y)| x && y) {
        bail!("a run matches both --a {a} and --b {b}: the two sides must be disjoint");
    }
    // Pairs are runs that met the same draws: equal rng keys (the replicate
    // under common random numbers; with independent cells nothing pairs).
    let replicate = labels(runs, "rng_key")?;
    let by_values: Vec<Vec<String>> = by.iter().map(|f| labels(runs, f)).collect::<anyhow::Result<_>>()?;
    let key = |i: usize| -> (Vec<String>, String) {
        (by_values.iter().map(|v| v[i].clone()).collect(), replicate[i].clone())
    };
    // (by values, replicate) → row in A; then the B rows that find a partner.
    let mut a_rows: BTreeMap<(Vec<String>, String), usize> = BTreeMap::new();
    for i in (0..runs.height()).filter(|&i| in_a[i]) {
        if let Some(other) = a_rows.insert(key(i), i) {
            bail!("--a {a} holds two runs of one replicate{}: {}", by_hint(by), tell_apart(runs, other, i, by));
        }
    }
    let mut groups: BTreeMap<Vec<String>, Vec<(usize, usize)>> = BTreeMap::new();
    let mut seen_b: BTreeMap<(Vec<String>, String), usize> = BTreeMap::new();
    for j in (0..runs.height()).filter(|&j| in_b[j]) {
        let k = key(j);
        if let Some(&other) = seen_b.get(&k) {
            bail!("--b {b} holds two runs of one replicate{}: {}", by_hint(by), tell_apart(runs, other, j, by));
        }
        seen_b.insert(k.clone(), j);
        if let Some(&i) = a_rows.get(&k) {
            groups.entry(k.0).or_default().push((i, j));
        }
    }
    if groups.is_empty() {
        bail!(
            "no run of --a {a} met the same draws as a run of --b {b} (a study with common_random_numbers = false has no pairs)"
        );
    }
    let mut groups: Vec<_> = groups.into_iter().collect();
    groups.sort_by(|x, y| numeric_order(&x.0, &y.0));
    // Each group's pairs in the order of their replicates, whatever the
    // rows' order (a sequential run's rounds come in turn): the means and
    // sequences then do not depend on it.
    let replicate_of = |i: usize| replicate[i].parse::<u64>().ok();
    for (_, pairs) in &mut groups {
        pairs.sort_by_key(|&(_, j)| replicate_of(j));
    }
    Ok(groups)
}

/// Values compared as numbers where both are, else as text.
pub fn numeric_order(x: &[String], y: &[String]) -> std::cmp::Ordering {
    for (p, q) in x.iter().zip(y) {
        let o = match (p.parse::<f64>(), q.parse::<f64>()) {
            (Ok(a), Ok(b)) => a.total_cmp(&b),
            _ => p.cmp(q),
        };
        if o.is_ne() {
            return o;
        }
    }
    x.len().cmp(&y.len())
}

/// The fields of the study that differ between runs `i` and `j` (two runs
/// of one replicate on one side): what `by` needs to tell them apart.
fn tell_apart(runs: &DataFrame, i: usize, j: usize, by: &[String]) -> String {
    let names: Vec<String> = runs.get_column_names().iter().map(|n| n.to_string()).collect();
    let identity = names.iter().skip_while(|n| *n != "rng_key").skip(1).take_while(|n| *n != "h");
    let differ: Vec<String> =
        identity.filter(|n| !by.contains(n)).filter(|n| labels(runs, n).is_ok_and(|v| v[i] != v[j])).cloned().collect();
    match differ.is_empty() {
        true => "nothing in the study's fields tells them apart".into(),
        false => format!("add {} to --by (it tells them apart)", differ.join(", ")),
    }
}

/// The pairs a comparison's confidence sequence is tuned to be narrowest
/// at: fixed, so that the sequence is one across every look.
pub const SEQUENCE_PLANNED_PAIRS: u64 = 1000;

/// B − A over the pairs for each column, per `by` group (the rows of
/// compare.csv), from runs.parquet's rows.
pub fn compare_runs(
    runs: &DataFrame,
    a: &Filter,
    b: &Filter,
    by: &[String],
    columns: &[String],
) -> anyhow::Result<Vec<Comparison>> {
    let source = source_column;
    for c in columns {
        runs_column(runs, &source(c))?;
    }
    let groups = pairs(runs, a, b, by)?;
    let diverged: Vec<bool> = runs.column("diverged")?.bool()?.iter().map(|v| v.unwrap_or(false)).collect();
    let mut read = Vec::new();
    for column in columns {
        let name = source(column);
        let is_bool = matches!(runs.column(&name).map(|c| c.dtype().clone()), Ok(DataType::Boolean));
        let values = anyhow::Context::with_context(f64_column(runs, &name), || format!("column `{name}`"))?;
        read.push((column, values, is_bool));
    }
    // Every (column, group) on its own, in parallel (the bootstrap is most
    // of an answer's time), collected in order.
    use rayon::prelude::*;
    let rows: Vec<(usize, usize)> = (0..read.len()).flat_map(|c| (0..groups.len()).map(move |g| (c, g))).collect();
    Ok(rows
        .into_par_iter()
        .map(|(c, g)| {
            let ((column, values, is_bool), (by_key, pairs)) = (&read[c], &groups[g]);
            compare_pairs(by_key, column, pairs, values, &diverged, *is_bool)
        })
        .collect())
}

/// One column of one group: the statistics of its pairs' differences.
fn compare_pairs(
    by_key: &[String],
    column: &str,
    pairs: &[(usize, usize)],
    values: &[Option<f64>],
    diverged: &[bool],
    is_bool: bool,
) -> Comparison {
    let mut da = Vec::new();
    let (mut dropped_a, mut dropped_b) = (0, 0);
    let mut xs = Vec::new();
    for &(i, j) in pairs {
        match (values[i], values[j]) {
            (Some(x), Some(y)) => {
                da.push(y - x);
                xs.push((x, y));
            }
            (None, y) => {
                dropped_a += 1;
                dropped_b += y.is_none() as usize;
            }
            (Some(_), None) => dropped_b += 1,
        }
    }
    let n_diverged = pairs.iter().filter(|&&(i, j)| diverged[i] || diverged[j]).count();
    let t = paired_t(&da, 0.95);
    let boot = bootstrap(&da);
    let (n01, n10) = (
        xs.iter().filter(|(x, y)| *x == 0.0 && *y == 1.0).count() as u64,
        xs.iter().filter(|(x, y)| *x == 1.0 && *y == 0.0).count() as u64,
    );
    let cs = (is_bool && !da.is_empty())
        .then(|| normal_mixture_cs(da.iter().sum(), da.len() as u64, 2.0, 0.95, SEQUENCE_PLANNED_PAIRS));
    let share = |f: &dyn Fn(f64) -> bool| {
        (!da.is_empty()).then(|| da.iter().filter(|&&d| f(d)).count() as f64 / da.len() as f64)
    };
    Comparison {
        by: by_key.to_vec(),
        column: column.to_string(),
        n_pairs: da.len(),
        n_dropped: pairs.len() - da.len(),
        n_dropped_a: dropped_a,
        n_dropped_b: dropped_b,
        n_diverged,
        mean_diff: (!da.is_empty()).then(|| da.iter().sum::<f64>() / da.len() as f64),
        mean_diff_lo: t.map(|t| t.lo),
        mean_diff_hi: t.map(|t| t.hi),
        p_ttest: t.map(|t| t.p).filter(|p| p.is_finite()),
        boot_lo: boot.map(|b| b.0),
        boot_hi: boot.map(|b| b.1),
        p_wilcoxon: wilcoxon_p(&da),
        frac_b_lower: share(&|d| d < 0.0),
        frac_equal: share(&|d| d == 0.0),
        p_mcnemar: is_bool.then(|| mcnemar_exact(n01, n10)),
        mean_diff_cs_lo: cs.map(|c| c.0),
        mean_diff_cs_hi: cs.map(|c| c.1),
        sign_settled: cs.map(|(lo, hi)| lo > 0.0 || hi < 0.0),
        diff_spread: (!da.is_empty()).then(|| {
            let (lo, hi) = da.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &d| (l.min(d), h.max(d)));
            hi - lo
        }),
    }
}

fn by_hint(by: &[String]) -> String {
    if by.is_empty() { String::new() } else { format!(" within --by {}", by.join(",")) }
}

/// compare.csv: a, b, the --by fields, then the statistics.
pub fn frame(a: &Filter, b: &Filter, by: &[String], rows: &[Comparison]) -> PolarsResult<DataFrame> {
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
    cols.push(Column::new("n_dropped_a".into(), rows.iter().map(|r| r.n_dropped_a as u64).collect::<Vec<_>>()));
    cols.push(Column::new("n_dropped_b".into(), rows.iter().map(|r| r.n_dropped_b as u64).collect::<Vec<_>>()));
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
    cols.push(f("mean_diff_cs_lo", |r| r.mean_diff_cs_lo));
    cols.push(f("mean_diff_cs_hi", |r| r.mean_diff_cs_hi));
    cols.push(Column::new("sign_settled".into(), rows.iter().map(|r| r.sign_settled).collect::<Vec<_>>()));
    DataFrame::new(n, cols)
}

/// The printed answer: first, per column, in how many `by` groups B − A is
/// below 0, above 0 or undecided at 95 %; then one line per group with its
/// fields as columns and each column's mean B − A with its interval, where
/// that fits the width, else per group a heading naming its fields and a
/// line per column (with the pairs where B is lower, where B equals A and
/// the p-values). Each column in its own unit (mm, mrad, N·m, s; booleans
/// as a difference of probabilities), to the digits its interval supports.
/// `limit` caps the lines (compare.csv has every row).
pub fn format_rows(rows: &[Comparison], a: &Filter, b: &Filter, by: &[String], limit: Option<usize>) -> String {
    use super::text::{WIDTH, wrap};
    let mut lines = wrap(&format!("B = {b} against A = {a}: mean B − A over pairs with its 95 % t interval"), 2);
    let groups: Vec<&[String]> = super::table::distinct(rows.iter().map(|r| r.by.as_slice()));
    let columns: Vec<&str> = super::table::distinct(rows.iter().map(|r| r.column.as_str()));
    if groups.len() > 1 {
        lines.extend(tally_lines(rows, &columns, groups.len()));
    }
    let wide = one_line_per_group(rows, by, &groups, &columns);
    if wide.iter().all(|l| l.chars().count() <= WIDTH) {
        lines.extend(wide);
    } else {
        lines.extend(block_per_group(rows, by, &groups));
    }
    lines.push("booleans (loss_of_control, false_alarm, detected): B − A is a difference of probabilities.".into());
    let total = lines.len();
    if let Some(limit) = limit.filter(|&l| total > l) {
        lines.truncate(limit.saturating_sub(1));
        lines.push(format!("… {} more lines: compare.csv has every row, --all prints them", total - lines.len()));
    }
    lines.into_iter().map(|l| l + "\n").collect()
}

/// Per column: the groups whose interval lies below 0, above 0, or holds it.
fn tally_lines(rows: &[Comparison], columns: &[&str], n_groups: usize) -> Vec<String> {
    let mut out = Vec::new();
    for c in columns {
        let of: Vec<&Comparison> = rows.iter().filter(|r| r.column == *c).collect();
        let below = of.iter().filter(|r| r.mean_diff_hi.is_some_and(|h| h < 0.0)).count();
        let above = of.iter().filter(|r| r.mean_diff_lo.is_some_and(|l| l > 0.0)).count();
        let without = of.iter().filter(|r| r.mean_diff_lo.is_none()).count();
        let none = match without {
            0 => String::new(),
            k => format!(" (of which {k} without an interval: fewer than two pairs with a value)"),
        };
        let dropped: usize = of.iter().map(|r| r.n_dropped).sum();
        let lost = if dropped > 0 {
            format!("; {dropped} pairs without a value left out (lost control)")
        } else {
            String::new()
        };
        out.extend(super::text::wrap(
            &format!(
                "  {c}: B − A below 0 in {below} of {n_groups} groups, above 0 in {above}, undecided in {}{none}{lost}",
                n_groups - below - above
            ),
            4,
        ));
    }
    out
}

/// One line per group: its `by` values, then each column's mean [interval].
fn one_line_per_group(rows: &[Comparison], by: &[String], groups: &[&[String]], columns: &[&str]) -> Vec<String> {
    let mut header: Vec<String> = by.iter().map(|f| f.rsplit('.').next().unwrap_or(f).to_string()).collect();
    header.push("pairs".into());
    for c in columns {
        let unit = super::units::shown(c).unit;
        header.push(if unit.is_empty() { (*c).to_string() } else { format!("{c} {unit}") });
    }
    let hdr: Vec<&str> = header.iter().map(String::as_str).collect();
    let mut t = super::text::Table::new(&hdr);
    for key in groups {
        let mut cells: Vec<String> = key.to_vec();
        let of: Vec<&Comparison> = rows.iter().filter(|r| r.by.as_slice() == *key).collect();
        cells.push(of.iter().map(|r| r.n_pairs + r.n_dropped).max().unwrap_or(0).to_string());
        for c in columns {
            cells.push(of.iter().find(|r| r.column == *c).filter(|r| r.mean_diff.is_some()).map_or("-".into(), |r| {
                let v = cells_of(r);
                format!("{} {}", v[3], v[4])
            }));
        }
        t.row(cells);
    }
    let mut out = Vec::new();
    if !by.is_empty() {
        out.push(format!("  by {}", by.join(", ")));
    }
    out.extend(t.lines(2));
    let dropped: Vec<String> = columns
        .iter()
        .filter_map(|c| {
            let of = rows.iter().filter(|r| r.column == *c);
            let (a, b, n) = of.fold((0, 0, 0), |(a, b, n), r| (a + r.n_dropped_a, b + r.n_dropped_b, n + r.n_dropped));
            (n > 0).then(|| format!("{c} ({a} A, {b} B)"))
        })
        .collect();
    if !dropped.is_empty() {
        let text = format!("  pairs left out for a run without a value (lost control): {}", dropped.join(", "));
        out.extend(super::text::wrap(&text, 4));
    }
    out
}

/// Per group: a heading naming its fields, then a line per column.
fn block_per_group(rows: &[Comparison], by: &[String], groups: &[&[String]]) -> Vec<String> {
    use super::text::{Table, heading, wrap};
    let mut lines = Vec::new();
    for key in groups {
        if !by.is_empty() {
            let fields: Vec<(String, String)> = by.iter().cloned().zip(key.iter().cloned()).collect();
            lines.extend(wrap(&format!("  {}", heading(&fields)), 4));
        }
        let mut t = Table::new(&[
            "column",
            "pairs",
            "unit",
            "mean B−A",
            "95 % interval",
            "p Wilcoxon",
            "B lower",
            "B = A",
            "p McNemar",
        ]);
        let mut dropped = Vec::new();
        for r in rows.iter().filter(|r| r.by.as_slice() == *key) {
            t.row(cells_of(r));
            if r.n_dropped > 0 {
                dropped.push(format!("{} ({} A, {} B)", r.column, r.n_dropped_a, r.n_dropped_b));
            }
        }
        lines.extend(t.lines(2));
        if !dropped.is_empty() {
            lines.extend(wrap(
                &format!("  pairs left out for a run without a value (lost control): {}", dropped.join(", ")),
                4,
            ));
        }
    }
    lines
}

/// One printed row of [`block_per_group`].
fn cells_of(r: &Comparison) -> Vec<String> {
    let shown = super::units::shown(&r.column);
    let width = match (r.mean_diff_lo, r.mean_diff_hi) {
        (Some(lo), Some(hi)) => (hi - lo) * shown.scale,
        _ => r.mean_diff.map_or(f64::NAN, |m| m.abs() * shown.scale),
    };
    let d = super::units::decimals_for(width);
    let num = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{:.d$}", x * shown.scale));
    let p =
        |v: Option<f64>| v.map_or("-".to_string(), |x| if x < 1e-4 { format!("{x:.1e}") } else { format!("{x:.4}") });
    let share = |v: Option<f64>| v.map_or("-".to_string(), |f| format!("{f:.3}"));
    vec![
        r.column.clone(),
        r.n_pairs.to_string(),
        if shown.unit.is_empty() { "-".into() } else { shown.unit.to_string() },
        num(r.mean_diff),
        format!("[{}, {}]", num(r.mean_diff_lo), num(r.mean_diff_hi)),
        p(r.p_wilcoxon),
        share(r.frac_b_lower),
        share(r.frac_equal),
        p(r.p_mcnemar),
    ]
}
