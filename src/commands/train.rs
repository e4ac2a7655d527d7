//! `scara-mc train`: the residual generators and the classifier trained
//! from a training file.

use std::path::PathBuf;

use anyhow::Context as _;
use scara_mc::model::mlp;
use scara_mc::train;

#[derive(clap::Args)]
pub struct TrainArgs {
    #[arg(long, default_value = "studies/training.toml")]
    config: PathBuf,
    /// Folder for paper_absolute.json, paper_increment.json and classifier.json.
    #[arg(long, default_value = "weights")]
    out: PathBuf,
}

pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    let out = a.out.as_path();
    let file = scara_mc::study::load_training_file(&a.config)?;
    let trained = train::train(&file)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let channels = ["q1", "q2", "q3", "qd1", "qd2", "qd3"];
    for (name, w) in [("paper_absolute", &trained.absolute), ("paper_increment", &trained.increment)] {
        let path = out.join(format!("{name}.json"));
        mlp::write_json(&path, w)?;
        println!("{name} ({:?} target) -> {}", w.target, path.display());
        println!("  {:>10} {:>14} {:>14} {:>14}", "channel", "train RMSE", "val RMSE", "sigma_r");
        for c in 0..6 {
            println!(
                "  {:>10} {:>14.6e} {:>14.6e} {:>14.6e}",
                channels[c], w.train_rmse[c], w.validation_rmse[c], w.sigma_r[c]
            );
        }
    }
    let path = out.join("classifier.json");
    mlp::write_json(&path, &trained.classifier)?;
    println!(
        "classifier -> {}: accuracy train {:.4}, validation {:.4} (per step, 4 classes)",
        path.display(),
        trained.classifier.train_accuracy,
        trained.classifier.validation_accuracy
    );
    Ok(())
}
