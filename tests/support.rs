//! What many test modules need, written once: reading a study from text,
//! the run options and the binary the tests drive, a flipped byte, a
//! relative difference, and one test body run on every engine
//! ([`engine_tests!`]). Fixtures stay with the concept they test.

use std::path::{Path, PathBuf};
use std::process::Command;

use scara_mc::engine::gpu::Gpu;
use scara_mc::engine::{Backend, Engine, lanes, reference};
use scara_mc::model::instance::{Context, Instance, Outcome};
use scara_mc::runner::{RunOptions, run_study};
use scara_mc::study::Study;

use crate::repo;

/// A study from `text`, named `name` (weights resolved from studies/), or
/// the refusal's words.
pub fn parse_study(text: &str, name: &str) -> Result<Study, String> {
    Study::from_text(text, &format!("{name}.toml"), &repo().join("studies"), name).map_err(|e| e.to_string())
}

/// The refusal of a study that must be refused.
pub fn refused_study(text: &str, name: &str) -> String {
    match parse_study(text, name) {
        Ok(_) => panic!("accepted a bad study:\n{text}"),
        Err(e) => e,
    }
}

/// The f32 engine on two threads into `out`, in chunks of `chunk`.
pub fn run_options(out: &Path, chunk: u64) -> RunOptions {
    RunOptions { chunk: Some(chunk), threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), out) }
}

/// `text` written to `dir/file`, loaded as a study and run on the f32 engine
/// (two threads, the default chunk) into `dir/out`: the folder and the study.
pub fn run_study_text(dir: &Path, file: &str, text: &str) -> (PathBuf, Study) {
    let path = dir.join(file);
    std::fs::write(&path, text).unwrap();
    let study = Study::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let out = dir.join("out");
    run_study(&study, &RunOptions { threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), &out) }).unwrap();
    (out, study)
}

/// The scara-mc binary of this build.
pub fn binary() -> Command {
    Command::new(env!("CARGO_BIN_EXE_scara-mc"))
}

/// Damages one byte of `path` at `at`.
pub fn flip(path: &Path, at: u64) {
    let mut bytes = std::fs::read(path).unwrap();
    bytes[at as usize] ^= 0x5a;
    std::fs::write(path, bytes).unwrap();
}

/// |a − b| relative to the larger; 0 where both are the same (infinities
/// included) or both absent, infinite where one is.
pub fn rel(a: Option<f64>, b: Option<f64>) -> f64 {
    match (a, b) {
        (Some(a), Some(b)) if a == b => 0.0,
        (Some(a), Some(b)) => (a - b).abs() / a.abs().max(b.abs()).max(1e-300),
        (None, None) => 0.0,
        _ => f64::INFINITY,
    }
}

/// The engine a test body of [`engine_tests!`] runs on.
pub enum TestEngine {
    F64,
    F32,
    Gpu(Box<std::sync::Mutex<Gpu>>),
}

impl TestEngine {
    /// The GPU engine on the adapter the GPU tests use (failing where none opens).
    pub fn gpu() -> TestEngine {
        TestEngine::Gpu(Box::new(std::sync::Mutex::new(crate::gpu::open_gpu())))
    }

    /// The outcomes of `instances`, in their order.
    pub fn run(&self, instances: &[Instance], ctx: &Context) -> Vec<Outcome> {
        match self {
            TestEngine::F64 => reference::run_batch(instances, ctx, &|_| {}),
            TestEngine::F32 => lanes::run_batch(instances, ctx, &|_| {}),
            TestEngine::Gpu(g) => g.lock().unwrap().run(instances, ctx, &|_| {}).unwrap().outcomes,
        }
    }
}

/// One test body, `fn NAME(engine: &TestEngine)`, run as three tests:
/// `NAME::on_f64`, `NAME::on_f32` and `NAME::on_the_gpu` (which the no-gpu
/// profile leaves out, as every test whose name ends in `on_the_gpu`).
#[macro_export]
macro_rules! engine_tests {
    ($name:ident) => {
        mod $name {
            #[test]
            fn on_f64() {
                super::$name(&$crate::support::TestEngine::F64)
            }
            #[test]
            fn on_f32() {
                super::$name(&$crate::support::TestEngine::F32)
            }
            #[test]
            fn on_the_gpu() {
                super::$name(&$crate::support::TestEngine::gpu())
            }
        }
    };
}
