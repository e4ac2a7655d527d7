//! Losing nothing: chunked output, resume after an interruption (in-process,
//! SIGINT, SIGTERM and kill -9), refusals, and shards merged by `aggregate`
//! (run as Slurm would run deploy/slurm/*.sbatch, as local processes).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use scara_mc::engine::{Backend, Engine};
use scara_mc::runner::{Interrupted, RunOptions, run_study};
use scara_mc::study::Study;

use crate::parity::MIXED;
use crate::scratch;
use crate::support::{binary, run_options};

const FINAL: [&str; 3] = ["runs.parquet", "summary.parquet", "summary.csv"];

/// The mixed parity study (every fault type, rule, law, generator) with
/// `replicates` per cell, written to `dir/study.toml`.
pub(crate) fn study_file(dir: &Path, replicates: u32) -> PathBuf {
    let path = dir.join("study.toml");
    std::fs::write(&path, MIXED.replace("replicates = 10", &format!("replicates = {replicates}"))).unwrap();
    path
}

fn opts(out: &Path, chunk: u64) -> RunOptions {
    run_options(out, chunk)
}

fn assert_same_results(a: &Path, b: &Path) {
    for f in FINAL {
        let (x, y) = (std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap());
        assert!(x == y, "{f} differs between {} and {}", a.display(), b.display());
    }
}

/// The mixed study with 2 replicates per cell, in chunks of 10, run whole
/// into `scratch(name)/whole` and again into `…/cut` stopped after 3 chunks:
/// (the scratch folder, the study, whole, cut, the stopped run's error).
fn whole_and_cut(name: &str) -> (PathBuf, Study, PathBuf, PathBuf, anyhow::Error) {
    let dir = scratch(name);
    let study = Study::load(&study_file(&dir, 2)).unwrap();
    let (whole, cut) = (dir.join("whole"), dir.join("cut"));
    run_study(&study, &opts(&whole, 10)).unwrap();
    let err = run_study(&study, &RunOptions { stop_after: Some(3), ..opts(&cut, 10) }).unwrap_err();
    (dir, study, whole, cut, err)
}

#[test]
fn a_resumed_run_writes_the_same_bytes_as_an_uninterrupted_one() {
    use scara_mc::results::folder::{Manifest, PartKind, part_path};
    let (dir, study, whole, cut, err) = whole_and_cut("resume_in_process");
    assert!(err.to_string().contains("--resume --backend cpu --precision f32"), "{err}");
    let manifest = Manifest::load(&whole).unwrap();
    assert_eq!(manifest.chunks, study.instance_count().div_ceil(10) as u64);
    // A run that writes every part itself stores them once, inside runs.parquet.
    assert_eq!(manifest.inline.len() as u64, manifest.chunks);
    assert!(!whole.join("parts").exists(), "no part files, nor an empty parts/, beside runs.parquet");

    let stop = err.downcast_ref::<Interrupted>().expect("an interruption");
    assert_eq!(stop.done, 3);
    assert!(err.to_string().contains("--resume"));
    assert!(!cut.join("runs.parquet").exists(), "no final files before every chunk is done");
    let stopped = Manifest::load(&cut).unwrap();
    assert_eq!(stopped.done, vec![0, 1, 2]);
    let store = cut.join(stopped.inline_file.as_deref().expect("the parts' file"));
    assert!(store.exists(), "the unfinished runs file holding the parts is kept");
    // A part from a chunk the manifest does not list (killed between the two
    // writes) is simply recomputed.
    std::fs::write(part_path(&cut, 5), manifest.part(&whole, 5).read(PartKind::Runs).unwrap()).unwrap();
    let report = run_study(&study, &RunOptions { resume: true, ..opts(&cut, 10) }).unwrap();
    assert_eq!(report.instances, study.instance_count() - 30, "only the missing chunks are computed");
    assert!(!store.exists(), "the parts were taken out of the unfinished file, and it was removed");
    assert_same_results(&whole, &cut);
    // Once published, the resumed run too keeps each part once, inside
    // runs.parquet, and a resume of it finds them there.
    let resumed = Manifest::load(&cut).unwrap();
    assert_eq!(resumed.inline.len() as u64, resumed.chunks);
    assert!(!cut.join("parts").exists(), "the part files went once runs.parquet held them");
    scara_mc::results::ledger::verify(&cut).unwrap();
    let again = run_study(&study, &RunOptions { resume: true, ..opts(&cut, 10) }).unwrap();
    assert_eq!(again.instances, 0);
    assert_same_results(&whole, &cut);
    // `aggregate` reads the parts inside a whole run's runs.parquet.
    let merged = dir.join("merged");
    scara_mc::runner::aggregate_shards(std::slice::from_ref(&whole), &merged, false, false).unwrap();
    assert_same_results(&whole, &merged);
    // Resuming a finished run (which kept no parts/ folder) computes nothing and changes nothing.
    let again = run_study(&study, &RunOptions { resume: true, ..opts(&whole, 10) }).unwrap();
    assert_eq!(again.instances, 0);
    assert_same_results(&merged, &whole);
}

#[test]
fn a_part_a_crash_cut_short_is_computed_again() {
    // Parts are written without a sync: after a crash of the machine one the
    // manifest lists may be short or empty, and resume must not trust it;
    // both where the parts are stored inside the growing runs file and where
    // they are files of their own (a resumed run's).
    use scara_mc::results::folder::{Manifest, part_path};
    let (_, study, whole, cut, _) = whole_and_cut("resume_damaged");
    let m = Manifest::load(&cut).unwrap();
    let store = cut.join(m.inline_file.as_deref().unwrap());
    let chunk2 = m.inline.iter().find(|p| p.chunk == 2).unwrap();
    let file = std::fs::OpenOptions::new().write(true).open(&store).unwrap();
    file.set_len(chunk2.offset + chunk2.length / 2).unwrap();
    let err = run_study(&study, &RunOptions { resume: true, stop_after: Some(2), ..opts(&cut, 10) }).unwrap_err();
    assert_eq!(err.downcast_ref::<Interrupted>().expect("an interruption").done, 4, "chunks 0, 1 kept; 2, 3 made");
    assert!(part_path(&cut, 3).exists(), "a resumed run writes its parts as files");
    let bytes = std::fs::read(part_path(&cut, 1)).unwrap();
    std::fs::write(part_path(&cut, 1), &bytes[..bytes.len() / 2]).unwrap();
    std::fs::write(part_path(&cut, 3), b"").unwrap();
    let report = run_study(&study, &RunOptions { resume: true, ..opts(&cut, 10) }).unwrap();
    assert_eq!(report.instances, study.instance_count() - 20, "only chunks 0 and 2 are kept");
    assert_same_results(&whole, &cut);
}

#[test]
fn runs_are_refused_where_they_would_lose_or_mix_work() {
    let dir = scratch("resume_refusals");
    let path = study_file(&dir, 1);
    let study = Study::load(&path).unwrap();
    let out = dir.join("out");
    let _ = run_study(&study, &RunOptions { stop_after: Some(1), ..opts(&out, 8) });
    // Non-empty folder without --resume or --force.
    let msg = run_study(&study, &opts(&out, 8)).unwrap_err().to_string();
    assert!(msg.contains("already holds a run") && msg.contains("--resume") && msg.contains("--force"), "{msg}");
    // A different seed, and a different backend, name what differs.
    std::fs::write(&path, std::fs::read_to_string(&path).unwrap().replace("seed = 77", "seed = 78")).unwrap();
    let other = Study::load(&path).unwrap();
    let msg = run_study(&other, &RunOptions { resume: true, ..opts(&out, 8) }).unwrap_err().to_string();
    assert!(msg.contains("seed: 77 in the folder, 78 in this run") && msg.contains("study file (SHA-256)"), "{msg}");
    let f64_opts = RunOptions { resume: true, backend: Backend::Cpu(Engine::CpuF64), ..opts(&out, 8) };
    let msg = run_study(&study, &f64_opts).unwrap_err().to_string();
    assert!(msg.contains("backend: cpu-f32 in the folder, cpu-f64 in this run"), "{msg}");
    // Nothing to resume in an empty folder; a folder with stray files needs --force.
    let msg = run_study(&study, &RunOptions { resume: true, ..opts(&dir.join("empty"), 8) }).unwrap_err().to_string();
    assert!(msg.contains("no run to resume"), "{msg}");
    let stray = dir.join("stray");
    std::fs::create_dir_all(&stray).unwrap();
    std::fs::write(stray.join("notes.txt"), "mine").unwrap();
    let msg = run_study(&study, &opts(&stray, 8)).unwrap_err().to_string();
    assert!(msg.contains("already holds files"), "{msg}");
    run_study(&study, &RunOptions { force: true, ..opts(&stray, 8) }).unwrap();
    assert!(stray.join("notes.txt").exists(), "--force removes only the tool's own files");
}

/// `scara-mc run` of the signal test: f64 on one thread, chunks of 64.
pub(crate) fn cli_run(study: &Path, out: &Path) -> Command {
    cli_run_in_chunks(study, out, 64)
}

/// `scara-mc run` on f64, one thread, in chunks of `chunk`.
pub(crate) fn cli_run_in_chunks(study: &Path, out: &Path, chunk: u64) -> Command {
    let mut c = binary();
    c.args(["run", "--quiet", "--precision", "f64", "--backend", "cpu", "--threads", "1", "--out"])
        .arg(out)
        .arg("--chunk")
        .arg(chunk.to_string())
        .arg(study);
    c
}

/// Starts `run`, waits until `chunks` parts are listed in the manifest,
/// sends `signal`, and returns the exit code (None when killed).
fn interrupt(study: &Path, out: &Path, signal: i32, chunks: usize) -> (Option<i32>, String) {
    let child = cli_run(study, out).stderr(Stdio::piped()).spawn().unwrap();
    let start = Instant::now();
    loop {
        let done = scara_mc::results::folder::Manifest::load(out).map(|m| m.done.len()).unwrap_or(0);
        if done >= chunks {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "no chunk finished within a minute");
        std::thread::sleep(Duration::from_millis(10));
    }
    // SAFETY: sending a signal to our own child process.
    unsafe { libc::kill(child.id() as i32, signal) };
    let out = child.wait_with_output().unwrap();
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn sigint_sigterm_and_kill_lose_nothing() {
    let dir = scratch("resume_signals");
    // 960 instances in 15 chunks of 64: a chunk takes a good fraction of a second.
    let study = study_file(&dir, 20);
    let whole = dir.join("whole");
    let st = cli_run(&study, &whole).output().unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    // At different chunk counts, kill -9 at three.
    let stops = [
        ("int", libc::SIGINT, 1),
        ("term", libc::SIGTERM, 4),
        ("kill", libc::SIGKILL, 2),
        ("kill-7", libc::SIGKILL, 7),
        ("kill-12", libc::SIGKILL, 12),
    ];
    for (name, signal, chunks) in stops {
        let out = dir.join(name);
        let (code, stderr) = interrupt(&study, &out, signal, chunks);
        let m = scara_mc::results::folder::Manifest::load(&out).unwrap();
        // Manifest saves are paced, so on a busy machine the last chunks can
        // finish between the save the test saw and the signal: a kill then
        // lands in the final phase, which the resume must survive as well.
        let finished_all = m.done.len() as u64 == m.chunks;
        assert!(
            m.done.len() >= chunks && (!finished_all || signal == libc::SIGKILL),
            "{name}: {} of {} chunks",
            m.done.len(),
            m.chunks
        );
        if signal == libc::SIGKILL {
            assert_eq!(code, None, "{name}");
        } else {
            // The chunk in flight is finished and flushed, and the message
            // gives the whole command that resumes (its backend included).
            assert_eq!(code, Some(130), "{name}: {stderr}");
            assert!(stderr.contains("--resume --backend cpu --precision f64"), "{name}: {stderr}");
        }
        let st = binary()
            .args(["run", "--quiet", "--precision", "f64", "--backend", "cpu", "--resume", "--out"])
            .arg(&out)
            .arg(&study)
            .output()
            .unwrap();
        assert!(st.status.success(), "{name}: {}", String::from_utf8_lossy(&st.stderr));
        assert_same_results(&whole, &out);
        // Nothing half-written is left behind: the final files grow under
        // temporary names during a run, and a killed run leaves them.
        let temps: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| scara_mc::results::folder::is_temp(n))
            .collect();
        assert!(temps.is_empty(), "{name}: {temps:?}");
    }
}

/// Runs deploy/slurm/sweep.sbatch once per array task with the variables
/// Slurm sets, then aggregate.sbatch, as local processes.
fn slurm_array(study: &Path, out: &Path, tasks: u32, skip: Option<u32>) -> std::process::Output {
    let repo = crate::repo();
    for id in (1..=tasks).filter(|&t| Some(t) != skip) {
        let st = Command::new("bash")
            .arg(repo.join("deploy/slurm/sweep.sbatch"))
            .env("SCARA_MC", env!("CARGO_BIN_EXE_scara-mc"))
            .env("STUDY", study)
            .env("OUT", out)
            .env("CHUNK", "8")
            .env("SCARA_MC_ARGS", "--backend cpu --precision f64")
            .env("SLURM_ARRAY_TASK_ID", id.to_string())
            .env("SLURM_ARRAY_TASK_MIN", "1")
            .env("SLURM_ARRAY_TASK_COUNT", tasks.to_string())
            .env("SLURM_CPUS_PER_TASK", "1")
            .output()
            .unwrap();
        assert!(st.status.success(), "task {id}: {}", String::from_utf8_lossy(&st.stderr));
    }
    Command::new("bash")
        .arg(repo.join("deploy/slurm/aggregate.sbatch"))
        .env("SCARA_MC", env!("CARGO_BIN_EXE_scara-mc"))
        .env("OUT", out)
        .output()
        .unwrap()
}

#[test]
fn shards_merge_into_the_files_of_one_run() {
    let dir = scratch("shards");
    let path = study_file(&dir, 2);
    let study = Study::load(&path).unwrap();
    let whole = dir.join("whole");
    run_study(&study, &RunOptions { backend: Backend::Cpu(Engine::CpuF64), ..opts(&whole, 8) }).unwrap();

    let out = dir.join("array");
    let agg = slurm_array(&path, &out, 4, None);
    assert!(agg.status.success(), "{}", String::from_utf8_lossy(&agg.stderr));
    assert_same_results(&whole, &out.join("all"));
    let m = scara_mc::results::folder::Manifest::load(&out.join("shard-3")).unwrap();
    assert_eq!(m.shard, (3, 4));
    assert!(m.done.iter().all(|c| c % 4 == 2));

    // A missing shard is named, and so is an overlap.
    let gap = dir.join("gap");
    let agg = slurm_array(&path, &gap, 4, Some(2));
    let msg = String::from_utf8_lossy(&agg.stderr);
    assert!(
        !agg.status.success() && msg.contains("chunks are missing") && msg.contains("from shard(s) 2 of 4"),
        "{msg}"
    );
    let dup = binary()
        .arg("aggregate")
        .arg(out.join("shard-1"))
        .arg(out.join("shard-1"))
        .arg("--out")
        .arg(dir.join("dup"))
        .output()
        .unwrap();
    let msg = String::from_utf8_lossy(&dup.stderr);
    assert!(!dup.status.success() && msg.contains("overlapping shards") && msg.contains("chunk 0 is in both"), "{msg}");
    // Merging into one of the shards would destroy it.
    let into = binary()
        .arg("aggregate")
        .arg(out.join("shard-1"))
        .arg(out.join("shard-2"))
        .arg("--out")
        .arg(out.join("shard-1"))
        .arg("--force")
        .output()
        .unwrap();
    let msg = String::from_utf8_lossy(&into.stderr);
    assert!(!into.status.success() && msg.contains("is (inside) the shard folder"), "{msg}");
    assert!(scara_mc::results::folder::Manifest::load(&out.join("shard-1")).is_ok(), "the shard survives");
}

/// Chunks smaller than a cell (parts wholly inside one cell, cells across
/// several parts): the streamed summary equals the summary of all runs at
/// once computed directly (crate::direct), with the delays on the step grid
/// (docs/MODEL.md §11.1): every column to 1e-12 (cells of 60 runs: the p95
/// columns are exact below 65,536; the sketch beyond is held to its bound in
/// src/results/stats.rs); and a folder left by a run killed before its
/// first manifest (an empty parts/, a temporary file) is taken as empty.
#[test]
fn the_streamed_summary_equals_the_whole_one() {
    use polars::prelude::*;
    let dir = scratch("resume_streamed_summary");
    let study = Study::load(&study_file(&dir, 60)).unwrap();
    let out = dir.join("out");
    std::fs::create_dir_all(out.join("parts")).unwrap();
    std::fs::write(out.join(".manifest.json.tmp"), "left by a killed run").unwrap();
    run_study(&study, &opts(&out, 25)).unwrap();
    let mut runs = scara_mc::results::table::read_parquet(&out.join("runs.parquet")).unwrap();
    assert_eq!(runs.height(), study.instance_count());
    // The step delay (k_a − k_f) t_s of each detected run.
    let ts = study.context.ts;
    let step: Vec<Option<u32>> = runs.column("alarm_step").unwrap().u32().unwrap().iter().collect();
    let onset: Vec<f64> = runs.column("fault_onset").unwrap().f64().unwrap().into_no_null_iter().collect();
    let detected: Vec<bool> =
        runs.column("detected").unwrap().bool().unwrap().iter().map(|v| v == Some(true)).collect();
    let delay: Vec<Option<f64>> = (0..runs.height())
        .map(|r| {
            let k_f = scara_mc::model::faults::first_step_at(onset[r], ts);
            step[r].filter(|_| detected[r]).map(|k| (k - k_f) as f64 * ts)
        })
        .collect();
    let n_delays = delay.iter().flatten().count();
    assert!(n_delays > 30, "{n_delays} delays are compared");
    runs.with_column(Column::new("detection_delay".into(), delay)).unwrap();
    let mut whole = crate::direct::summary_frame(&study, &runs).unwrap();
    // The excess detection probability pairs cells, so it is added once all are summarised.
    scara_mc::results::aggregate::add_excess_detection(&mut whole, &study, &[]).unwrap();
    let streamed = scara_mc::results::table::read_parquet(&out.join("summary.parquet")).unwrap();
    assert_eq!(whole.shape(), streamed.shape());
    assert_eq!(whole.get_column_names(), streamed.get_column_names());
    for c in whole.columns() {
        let name = c.name().as_str();
        let (a, b) = (c.as_materialized_series(), streamed.column(name).unwrap().as_materialized_series());
        let tolerance = 1e-12;
        if let (Ok(x), Ok(y)) = (a.cast(&DataType::Float64), b.cast(&DataType::Float64)) {
            for (u, v) in x.f64().unwrap().iter().zip(y.f64().unwrap().iter()) {
                match (u, v) {
                    (Some(u), Some(v)) => {
                        assert!((u - v).abs() <= tolerance * u.abs().max(v.abs()).max(1e-300), "{name}: {u} vs {v}")
                    }
                    (u, v) => assert_eq!(u.is_some(), v.is_some(), "{name}"),
                }
            }
        } else {
            assert!(a.equals_missing(b), "{name}");
        }
    }
}
