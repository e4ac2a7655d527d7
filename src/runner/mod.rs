//! Running a study on a backend (CPU f64, CPU f32 or GPU) and writing its
//! output folder.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use indicatif::{ProgressBar, ProgressStyle};

use crate::engine::{Backend, Engine, Prepared, Simulated, Tallying, gpu};
use crate::estimate::{Estimate, Plan};
use crate::io::{self, FolderLock, Publication};
use crate::model::detector::Rule;
use crate::model::instance::Instance;
use crate::results::finalize::{self, ChunkParts, Summaries};
use crate::results::folder::{self, EncodedChunk, PartKind};
use crate::results::ledger::{Contents, StudyFile};
use crate::results::summary::SummaryTable;
use crate::results::tally::Tally;
use crate::results::{aggregate, detection, runs};
use crate::study::{Rows, Study};

mod open;
mod options;
mod pipeline;
mod rounds;
mod shards;
mod signals;

use open::{open_folder, write_study_copy};
pub use options::{MAX_CHUNKS, RunOptions, default_chunk, resume_command, thread_pool};
use pipeline::*;
pub use pipeline::{run_study, simulate, simulate_study};
pub use rounds::{Answered, Look, run_and_answer, run_to_stop};
pub use shards::aggregate_shards;
pub use signals::install_interrupt_handler;
use signals::*;

/// What a finished run reports.
#[derive(Debug, Default)]
pub struct RunReport {
    pub instances: usize,
    pub seconds: f64,
    /// Of `seconds`, the simulation's (the part that grows with the instances).
    pub simulation_seconds: f64,
    /// The printed summary; empty for a shard (its folder holds parts only).
    pub summary_text: String,
    pub note: String,
    /// Every warning of the run (the study's and the summary's), in full:
    /// `warnings::grouped` prints them, DIR/warnings.txt holds them.
    pub warnings: Vec<crate::results::warnings::Warning>,
    /// The cases that lose control in 5 % of runs or more, in words.
    pub lost_control: Vec<String>,
}

/// A run stopped before all its chunks were done (Ctrl-C, SIGTERM).
#[derive(Debug, thiserror::Error)]
#[error("interrupted after {done} of {total} chunks; the finished ones are kept in {dir}. Resume with: {resume}")]
pub struct Interrupted {
    pub dir: String,
    pub done: usize,
    pub total: usize,
    /// The command that continues this run (its study, folder, backend, shard).
    pub resume: String,
}
