//! `scara-mc compare DIR --a … --b …`: the paired comparison of two sets of
//! runs, to DIR/compare.csv.

use std::path::PathBuf;

use scara_mc::results::compare;

use super::{check, next};

#[derive(clap::Args)]
pub struct CompareArgs {
    dir: PathBuf,
    /// The runs of side A: FIELD=VALUE[,FIELD=VALUE...] over runs.parquet columns (e.g. case=never).
    #[arg(long)]
    a: compare::Filter,
    /// The runs of side B, disjoint from A.
    #[arg(long)]
    b: compare::Filter,
    /// Pair A and B only within equal values of these fields (and the same replicate).
    #[arg(long, value_delimiter = ',')]
    by: Vec<String>,
    /// Columns to compare (default: loss of control, post-fault errors, joint-1 torque, false_alarm,
    /// detected; loss_of_control is always among them).
    #[arg(long, value_delimiter = ',')]
    columns: Vec<String>,
    /// Print every row (by default at most 40 lines; compare.csv has every row).
    #[arg(long)]
    all: bool,
    /// Read the folder's files without checking them against its manifest (what is written is marked unverified).
    #[arg(long)]
    no_verify: bool,
}

pub fn run(a: CompareArgs) -> anyhow::Result<()> {
    let (dir, by) = (a.dir.as_path(), &a.by);
    let columns: Vec<String> = if a.columns.is_empty() {
        compare::DEFAULT_COLUMNS.iter().map(|c| c.to_string()).collect()
    } else {
        compare::with_loss_of_control(&a.columns)
    };
    let rows = compare::compare_with(dir, &a.a, &a.b, by, &columns, check(a.no_verify))?;
    if let Some(n) = scara_mc::results::table::RunColumns::sample(dir) {
        eprintln!(
            "note: {} keeps a sample of its rows ([output] runs = {{ sample = {n} }}): these pairs are each cell's first {n} replicates, not every run",
            dir.display()
        );
    }
    let limit = (!a.all).then_some(compare::PRINTED_LINES);
    print!("{}", compare::format_rows(&rows, &a.a, &a.b, by, limit));
    println!("{}", dir.join("compare.csv").display());
    next(&format!("scara-mc report {} puts compare.csv first", dir.display()));
    Ok(())
}
