//! Reading a training file (`scara-mc train`'s input): its fields, then the
//! study's own checks of a clock and an arm. Here rather than in `train`, so
//! that training builds on studies' checks without studies and training
//! importing each other (study reads nets' training records through `train`).

use std::path::Path;

use super::{check_clock, check_fixed_arm};
use crate::train::TrainingFile;

/// Reads a training file, refusing unknown fields with their path.
pub fn load_training_file(path: &Path) -> anyhow::Result<TrainingFile> {
    let text = crate::io::read_input_text(path, crate::io::MAX_TABLE_BYTES)
        .map_err(|e| crate::error::InputError::unreadable(path.display().to_string(), &e))?;
    let de = toml::Deserializer::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let file: TrainingFile = serde_path_to_error::deserialize(de).map_err(|e| {
        let reason = crate::error::plain(&e.inner().to_string());
        anyhow::anyhow!("{}: field `{}`: {reason}", path.display(), e.path())
    })?;
    if !file.trajectory.iter().any(|t| t.validation) || file.trajectory.iter().all(|t| t.validation) {
        anyhow::bail!(
            "{}: field `trajectory`: needs training paths and at least one with validation = true",
            path.display()
        );
    }
    // The study's own checks of a clock and an arm.
    let t = &file.training;
    check_clock("training", t.episode, t.control_period, t.t_arm)
        .and_then(|_| check_fixed_arm(&file.plant.plant()))
        .map_err(|e| e.in_file(path.display().to_string(), ""))?;
    Ok(file)
}
