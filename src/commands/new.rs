//! `scara-mc new STUDY`: a commented study that runs as it is.

use std::path::PathBuf;

use scara_mc::study::templates::{self, Template};

use super::next;

#[derive(clap::Args)]
pub struct NewArgs {
    /// The study file to write.
    study: PathBuf,
    #[arg(long, value_enum, default_value = "trade-off")]
    template: Template,
    /// Replace an existing file.
    #[arg(long)]
    force: bool,
}

pub fn run(a: NewArgs) -> anyhow::Result<()> {
    templates::write_new(&a.study, a.template, a.force)?;
    println!("{}", a.study.display());
    next(&a.template.next(&a.study));
    Ok(())
}
