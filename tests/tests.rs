//! One integration-test binary; each module is one concept.

mod cli;
mod closed_loop;
mod detector;
mod gpu;
mod model;
mod parity;
mod rng;
mod study;
mod training;
mod trajectory;

use std::path::PathBuf;

/// The repository root (tests read the shipped studies and weights).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh empty folder under the target directory.
pub fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
