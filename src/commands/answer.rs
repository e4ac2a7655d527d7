//! `scara-mc answer DIR`: the questions of DIR's study (or of an edited
//! copy) answered again from the folder's data.

use std::path::PathBuf;

use anyhow::Context as _;
use scara_mc::results::answers;
use scara_mc::results::ledger;
use scara_mc::study::Study;

use super::check;

#[derive(clap::Args)]
pub struct AnswerArgs {
    dir: PathBuf,
    /// Only the question of this name.
    #[arg(long, value_name = "NAME")]
    question: Option<String>,
    /// Read the questions from this study file instead of DIR/study.toml.
    #[arg(long, value_name = "FILE")]
    study: Option<PathBuf>,
    /// Read the folder's files without checking them against its manifest (what is written is marked unverified).
    #[arg(long)]
    no_verify: bool,
}

pub fn run(a: AnswerArgs) -> anyhow::Result<()> {
    let (dir, study, only, check) = (a.dir.as_path(), a.study.as_deref(), a.question.as_deref(), check(a.no_verify));
    if !dir.is_dir() {
        return Err(ledger::no_such_folder(dir));
    }
    let path = study.map_or_else(|| dir.join("study.toml"), std::path::Path::to_path_buf);
    let text = scara_mc::io::read_input_text(&path, scara_mc::io::MAX_STUDY_BYTES)
        .with_context(|| format!("reading the study's questions from {}", path.display()))?;
    let mut questions = Study::questions_in(&text, &path.display().to_string())?;
    if let Some(name) = only {
        let names: Vec<String> = questions.iter().map(|q| q.name.clone()).collect();
        questions.retain(|q| q.name == name);
        if questions.is_empty() {
            anyhow::bail!("{} asks no question `{name}`; it asks: {}", path.display(), names.join(", "));
        }
    }
    if questions.is_empty() {
        anyhow::bail!(
            "{} asks no question ([[question]]) and has no [evaluate]: add one (docs/GUIDE.md, \"Questions\"), then `scara-mc answer {} --study FILE`",
            path.display(),
            dir.display()
        );
    }
    let answered = answers::answer_with(dir, &questions, check, "answer")?;
    print!("{}", answers::format(&answered));
    Ok(())
}
