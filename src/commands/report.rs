//! `scara-mc report DIR`: one self-contained HTML file, DIR/report.html.

use std::path::PathBuf;

use scara_mc::results::report;

use super::{check, next};

#[derive(clap::Args)]
pub struct ReportArgs {
    dir: PathBuf,
    /// Read the folder's files without checking them against its manifest (what is written is marked unverified).
    #[arg(long)]
    no_verify: bool,
}

pub fn run(a: ReportArgs) -> anyhow::Result<()> {
    let path = report::write_report_with(&a.dir, check(a.no_verify))?;
    println!("{}", path.display());
    next("open it in a browser; it is one self-contained file");
    Ok(())
}
