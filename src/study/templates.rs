//! `scara-mc new`: a commented study that runs as it is, from one of three
//! templates (studies/templates/ and the paper's own study), and what to
//! run next.

use std::path::Path;

/// The study a template starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Template {
    /// λ*(h) for false-alarm targets, from one pass over every (h, λ).
    TradeOff,
    /// Never, the detector and the oracle switching, compared pair by pair.
    Switching,
    /// The paper's three cases.
    Paper,
}

impl Template {
    pub fn text(self) -> &'static str {
        match self {
            Template::TradeOff => include_str!("../../studies/templates/trade-off.toml"),
            Template::Switching => include_str!("../../studies/templates/switching.toml"),
            Template::Paper => include_str!("../../studies/paper.toml"),
        }
    }

    /// The commands that follow, for a study written to `path`.
    pub fn next(self, path: &Path) -> String {
        let stem = path.file_stem().map_or("study".into(), |s| s.to_string_lossy().into_owned());
        let (study, out) = (path.display(), format!("out/{stem}"));
        match self {
            Template::TradeOff => format!("scara-mc run {study} --out {out} --precision f32; then scara-mc plot {out}"),
            Template::Switching => format!(
                "scara-mc run {study} --out {out} --precision f32; then scara-mc compare {out} --a case=never --b case=detector --by fault.type"
            ),
            Template::Paper => {
                format!("scara-mc run {study} --out {out}; then scara-mc plot {out}; scara-mc report {out}")
            }
        }
    }
}

/// Writes the template to `path`, refusing to replace a file unless `force`.
pub fn write_new(path: &Path, template: Template, force: bool) -> anyhow::Result<()> {
    if path.exists() && !force {
        anyhow::bail!("{} exists: choose another name, or give --force to replace it", path.display());
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        crate::io::create_dir(dir)?;
    }
    crate::io::write_atomic(path, template.text().as_bytes())
}
