//! `scara-mc calibrate DIR`: λ*(h) for false-alarm targets from a one-pass
//! evaluation, to DIR/calibration.csv (earlier targets kept).

use std::path::PathBuf;

use scara_mc::results::calibrate;

use super::{check, next};

#[derive(clap::Args)]
pub struct CalibrateArgs {
    dir: PathBuf,
    /// Targets in false alarms per hour of armed fault-free operation (e.g. 1,10,100).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true, required_unless_present = "target_fap")]
    target_fa_per_hour: Vec<f64>,
    /// Targets in false-alarm probability per episode (e.g. 0.01,0.05).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    target_fap: Vec<f64>,
    /// Confidence of the one-sided upper bound that must meet the target.
    #[arg(long, default_value_t = 0.95, allow_negative_numbers = true)]
    confidence: f64,
    /// Print every evaluated h (calibration.csv always has them all).
    #[arg(long)]
    all_h: bool,
    /// Read the folder's files without checking them against its manifest (what is written is marked unverified).
    #[arg(long)]
    no_verify: bool,
}

pub fn run(a: CalibrateArgs) -> anyhow::Result<()> {
    let targets: Vec<calibrate::Target> = a
        .target_fa_per_hour
        .into_iter()
        .map(calibrate::Target::PerHour)
        .chain(a.target_fap.into_iter().map(calibrate::Target::PerEpisode))
        .collect();
    let dir = a.dir.as_path();
    let rows = calibrate::calibrate_with(dir, &targets, a.confidence, check(a.no_verify), "calibrate")?;
    calibrate::format_grouped(&rows, a.confidence, a.all_h).iter().for_each(|l| println!("{l}"));
    let path = dir.join(calibrate::CALIBRATION);
    let kept: Vec<String> = calibrate::earlier_targets(&path)?
        .into_iter()
        .filter(|(t, _)| !targets.contains(t))
        .map(|(t, c)| format!("{t} (at {:.0} %)", c * 100.0))
        .collect();
    if !kept.is_empty() {
        eprintln!("note: {} keeps the targets it had: {}", path.display(), kept.join("; "));
    }
    println!("{}", path.display());
    next(&format!("scara-mc plot {} draws the matched false-alarm figures", dir.display()));
    Ok(())
}
