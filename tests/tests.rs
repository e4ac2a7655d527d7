//! One integration-test binary; each module is one concept.

mod answers;
mod arm;
mod cli;
mod clock;
mod closed_loop;
mod compare;
mod confseq;
mod detector;
mod direct;
mod draws;
mod encoder;
mod evaluate;
mod fuzz;
mod gpu;
mod independent;
mod io_faults;
mod layout;
mod ledger;
mod model;
mod null_model;
mod parity;
mod properties;
mod report;
mod resume;
mod rng;
mod rounds;
mod rows;
mod sequential;
mod study;
mod support;
mod switching;
mod training;
mod trajectory;
mod tune;

use std::path::PathBuf;

/// The repository root (tests read the shipped studies and weights);
/// SCARA_MC_REPO overrides it for a test binary run elsewhere.
pub fn repo() -> PathBuf {
    std::env::var_os("SCARA_MC_REPO").map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from)
}

/// A fresh empty folder under the target directory (or SCARA_MC_SCRATCH).
pub fn scratch(name: &str) -> PathBuf {
    let base =
        std::env::var_os("SCARA_MC_SCRATCH").map_or_else(|| PathBuf::from(env!("CARGO_TARGET_TMPDIR")), PathBuf::from);
    let dir = base.join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
