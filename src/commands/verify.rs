//! `scara-mc verify DIR`: a folder checked end to end against its ledger.
//! Prints what matched; an unfinished run is a failure (exit 1) that says
//! how to finish it, a shard's parts a success that says it is a shard.

use std::path::PathBuf;

use scara_mc::results::ledger::{self, FolderState};

#[derive(clap::Args)]
pub struct VerifyArgs {
    dir: PathBuf,
}

pub fn run(a: VerifyArgs) -> anyhow::Result<()> {
    let dir = a.dir.as_path();
    let checked = ledger::verify_folder(dir)?;
    for line in &checked.lines {
        println!("{line}");
    }
    for note in &checked.notes {
        eprintln!("note: {note}");
    }
    match checked.state {
        FolderState::Finished => {
            println!("{}: all {} files and parts match their checksums", dir.display(), checked.lines.len())
        }
        FolderState::Shard { done, total } => println!(
            "{}: a shard with {done} of its {total} chunks, all matching their checksums{}",
            dir.display(),
            if done == total { "; merge the shards with `scara-mc aggregate`" } else { "; resume it to finish" }
        ),
        FolderState::Unfinished { done, total } => anyhow::bail!(
            "{} is unfinished: {done} of {total} chunks done (those match), nothing published; finish it with `scara-mc run STUDY --out {} --resume`",
            dir.display(),
            dir.display()
        ),
    }
    Ok(())
}
