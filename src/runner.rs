//! Running a study on a backend (CPU f64, CPU f32 or GPU) and writing its
//! output folder.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, bail};
use indicatif::{ProgressBar, ProgressStyle};
use polars::prelude::DataFrame;

use crate::engine::{Backend, Prepared, gpu};
use crate::model::detector::Rule;
use crate::model::instance::{Instance, Outcome};
use crate::results::tally::Tally;
use crate::results::{aggregate, detection, folder, table};
use crate::study::Study;

/// How a run is carried out.
#[derive(Clone)]
pub struct RunOptions {
    pub backend: Backend,
    pub out: PathBuf,
    /// Worker threads; 0 means all cores.
    pub threads: usize,
    /// Start over in an output folder that already holds a run.
    pub force: bool,
    /// Continue the run in the output folder: compute only missing chunks.
    pub resume: bool,
    /// Instances per chunk (None: 65,536 on the CPU, 1,048,576 on a GPU;
    /// a resumed run keeps its folder's).
    pub chunk: Option<u64>,
    /// (K, N): run only shard K of N (1-based).
    pub shard: (u64, u64),
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Stop as if interrupted after this many chunks (tests of resume).
    pub stop_after: Option<usize>,
}

impl RunOptions {
    pub fn new(backend: Backend, out: impl Into<PathBuf>) -> RunOptions {
        RunOptions {
            backend,
            out: out.into(),
            threads: 0,
            force: false,
            resume: false,
            chunk: None,
            shard: (1, 1),
            progress: false,
            stop_after: None,
        }
    }
}

/// What a finished run reports.
#[derive(Debug)]
pub struct RunReport {
    pub instances: usize,
    pub seconds: f64,
    /// The printed summary; empty for a shard (its folder holds parts only).
    pub summary_text: String,
    pub note: String,
}

/// A run stopped before all its chunks were done (Ctrl-C, SIGTERM).
#[derive(Debug, thiserror::Error)]
#[error(
    "interrupted after {done} of {total} chunks; the finished ones are kept in {dir}. Resume with: scara-mc run STUDY --out {dir} --resume"
)]
pub struct Interrupted {
    pub dir: String,
    pub done: usize,
    pub total: usize,
}

static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // A second signal ends the process at once.
    if INTERRUPTED.swap(true, std::sync::atomic::Ordering::SeqCst) {
        // SAFETY: _exit is async-signal-safe.
        unsafe { libc::_exit(130) };
    }
}

/// SIGINT and SIGTERM finish the chunk in flight, then stop the run.
pub fn install_interrupt_handler() {
    #[cfg(unix)]
    // SAFETY: the handler only touches an atomic (and _exit), both async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

fn interrupted() -> bool {
    INTERRUPTED.load(std::sync::atomic::Ordering::SeqCst)
}

/// A rayon pool with `threads` workers (0: one per core).
pub fn thread_pool(threads: usize) -> anyhow::Result<rayon::ThreadPool> {
    Ok(rayon::ThreadPoolBuilder::new().num_threads(threads).build()?)
}

/// A bar on stderr counting `len` units named by `unit` (hidden unless `show`).
fn progress_bar(len: u64, show: bool, unit: &str) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(len);
    b.set_style(
        ProgressStyle::with_template(&format!("{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {unit}, eta {{eta}}"))
            .expect("valid template")
            .progress_chars("=> "),
    );
    b
}

/// Simulates `instances`, in their order, on the prepared backend, with
/// progress to `bar`.
pub fn simulate(
    prepared: &Prepared,
    instances: &[Instance],
    pool: &rayon::ThreadPool,
    bar: &ProgressBar,
) -> anyhow::Result<(Vec<Outcome>, Option<gpu::RunInfo>)> {
    Ok(pool.install(|| prepared.run(instances, &|n| bar.inc(n as u64)))?)
}

/// Instances per chunk when the user names none: 65,536 on the CPU,
/// 1,048,576 on a GPU, fewer where the study evaluates many settings (a
/// chunk's alarm rows, instances × settings, stay near 4 million).
pub fn default_chunk(study: &Study, backend: &Backend) -> u64 {
    let size = match backend {
        Backend::Cpu(_) => 65_536,
        Backend::Gpu(_) => 1 << 20,
    };
    match &study.context.evaluate {
        Some(g) => {
            let most =
                [Rule::Threshold, Rule::Classifier, Rule::Cusum].map(|r| g.len(r)).into_iter().max().unwrap_or(1);
            (size / most.max(1) as u64 * 64).clamp(1024, size)
        }
        None => size,
    }
}

/// Simulates every instance of `study` chunk by chunk as `run` does
/// (expansion from the study included) and drops the outcomes: the
/// simulation's own time, the peer a run's wall time is compared with to
/// give its host share. Returns the seconds taken.
pub fn simulate_study(study: &Study, backend: &Backend, threads: usize, chunk: Option<u64>) -> anyhow::Result<f64> {
    let chunk = chunk.unwrap_or_else(|| default_chunk(study, backend)).max(1);
    let pool = thread_pool(threads)?;
    let start = Instant::now();
    let prepared = backend.prepare(&study.context)?;
    let total = study.instance_count() as u64;
    let bar = ProgressBar::hidden();
    for first in (0..total).step_by(chunk as usize) {
        let instances = expand(study, first as u32..(first + chunk).min(total) as u32, &pool);
        simulate(&prepared, &instances, &pool, &bar)?;
    }
    Ok(start.elapsed().as_secs_f64())
}

/// The instances of `range`, expanded from the study on the pool's workers.
fn expand(study: &Study, range: std::ops::Range<u32>, pool: &rayon::ThreadPool) -> Vec<Instance> {
    use rayon::prelude::*;
    pool.install(|| range.into_par_iter().map(|i| study.instance(i)).collect())
}

/// Prepares the output folder: a fresh manifest, or (with `resume`) the
/// folder's own after checking that it is the same run.
fn open_folder(study: &Study, study_text: &[u8], opts: &RunOptions) -> anyhow::Result<folder::Manifest> {
    let out = &opts.out;
    let default_chunk = default_chunk(study, &opts.backend);
    let (k, n) = opts.shard;
    if n == 0 || k == 0 || k > n {
        bail!("--shard {k}/{n}: K must be in 1..=N");
    }
    if opts.chunk == Some(0) {
        bail!("--chunk must be at least 1");
    }
    let mut fresh =
        folder::Manifest::new(study, study_text, opts.chunk.unwrap_or(default_chunk), opts.shard, opts.backend.name());
    if let Backend::Gpu(g) = &opts.backend {
        fresh.adapter = Some(serde_json::to_value(&g.adapter)?);
    }
    let has_run = out.join(folder::MANIFEST).exists();
    if opts.resume {
        if !has_run {
            bail!("{} holds no run to resume (no {}); run without --resume", out.display(), folder::MANIFEST);
        }
        let mut m = folder::Manifest::load(out)?;
        // The chunk size is the folder's; everything else must match.
        fresh.chunk_size = m.chunk_size;
        fresh.chunks = m.chunks;
        if let Some(why) = m.mismatch(&fresh) {
            bail!("cannot resume the run in {}: it differs from this one in {why}", out.display());
        }
        if m.shard != opts.shard {
            bail!(
                "cannot resume the run in {}: it is shard {}/{}, this is {k}/{n}",
                out.display(),
                m.shard.0,
                m.shard.1
            );
        }
        let evaluates = study.context.evaluate.is_some();
        // Parts stored inside a runs file become files of their own: this
        // run writes the final files anew from the parts (a finished run
        // keeps no empty parts/ folder).
        std::fs::create_dir_all(out.join("parts")).with_context(|| format!("creating {}", out.display()))?;
        m.write_out_inline_parts(out)?;
        // Parts are written without waiting for the disk: one a crash of the
        // machine left missing or damaged is computed again.
        let alarms = evaluates && study.write_alarms;
        let intact = |c: u64| {
            folder::part_rows(&folder::part_path(out, c)) == Some(m.range(c).len())
                && (!evaluates || folder::part_rows(&folder::tally_part_path(out, c)).is_some())
                && (!alarms || folder::part_rows(&detection::alarms_part_path(out, c)).is_some())
        };
        m.done = m.done.iter().copied().filter(|&c| intact(c)).collect();
        // What a killed run was writing (its final files grow under temporary names).
        folder::remove_temps(out)?;
        return Ok(m);
    }
    if out.exists() {
        // A folder holding only what a run killed before its first manifest
        // wrote (an empty parts/, a temporary file) counts as empty.
        let mut names = Vec::new();
        for e in std::fs::read_dir(out)? {
            names.push(e?.file_name().to_string_lossy().into_owned());
        }
        let leftover = |n: &String| n == "parts" || n == "study.toml" || folder::is_temp(n);
        let parts_empty = std::fs::read_dir(out.join("parts")).map_or(true, |mut d| d.next().is_none());
        let only_leftovers = !has_run && parts_empty && names.iter().all(leftover);
        let non_empty = !names.is_empty() && !only_leftovers;
        if non_empty && !opts.force {
            let what = if has_run { "a run" } else { "files" };
            bail!(
                "{} already holds {what}; pass --resume to continue a run, or --force to start over (it removes the earlier run's files)",
                out.display()
            );
        }
        if opts.force || only_leftovers {
            folder::clear(out)?;
        }
    }
    std::fs::create_dir_all(out.join("parts")).with_context(|| format!("creating {}", out.display()))?;
    Ok(fresh)
}

/// Runs the study chunk by chunk into `opts.out`: each chunk's
/// `parts/runs-NNNNNN.parquet` and the manifest are written as it finishes;
/// when every chunk is there (and this is not a shard of several) the final
/// `runs.parquet`, `summary.parquet`, `summary.csv`, `traces.parquet` (when
/// the study traces), `study.toml` and `run.json` follow. SIGINT/SIGTERM
/// (after [`install_interrupt_handler`]) stop after the chunk in flight with
/// an [`Interrupted`] error.
pub fn run_study(study: &Study, opts: &RunOptions) -> anyhow::Result<RunReport> {
    let start = Instant::now();
    let study_text = std::fs::read(&study.path).with_context(|| format!("re-reading {}", study.path.display()))?;
    let manifest = open_folder(study, &study_text, opts)?;
    let out = &opts.out;
    manifest.save(out)?;
    crate::io::write_atomic(&out.join("study.toml"), &study_text)?;

    let todo: Vec<u64> = manifest.own_chunks().filter(|c| !manifest.done.contains(c)).collect();
    let own_total = manifest.own_chunks().count();
    let todo_instances: u64 = todo.iter().map(|&c| manifest.range(c).len() as u64).sum();
    let ranges: Vec<std::ops::Range<u32>> = todo.iter().map(|&c| manifest.range(c)).collect();
    let bar = progress_bar(todo_instances, opts.progress, "instances");
    let pool = thread_pool(opts.threads)?;
    let mut info: Option<gpu::RunInfo> = None;
    // The f32 tables are built once for every chunk of this run.
    let t_prepare = Instant::now();
    let prepared = opts.backend.prepare(&study.context)?;
    let prepare_seconds = t_prepare.elapsed().as_secs_f64();
    let mut sim_seconds = 0.0;
    // Each finished chunk becomes its part (and is recorded in the manifest)
    // while the next chunk simulates: both are jobs of the one worker pool,
    // so the writing fills the workers' gaps instead of competing with them
    // as a thread of its own would (one chunk in flight at most, so memory
    // stays bounded).
    let mut manifest = manifest;
    let mut saver = ManifestSaver::new(out);
    // A run that writes every part of the study itself, in order, also
    // summarises each cell as its rows go by; the final files then need no
    // second reading of the parts.
    let whole = manifest.done.is_empty() && manifest.shard.1 == 1;
    let mut summaries = if whole { Some(folder::Summaries::new(study, Some(out))?) } else { None };
    if let Some((runs, alarms)) = summaries.as_ref().and_then(|s| s.file_names()) {
        (manifest.inline_file, manifest.alarms_inline_file) = (Some(runs), alarms);
    }
    let evaluates = study.context.evaluate.is_some();
    let mut write = |(c, instances, outcomes): (u64, Vec<Instance>, Vec<Outcome>)| -> anyhow::Result<()> {
        let mut part = aggregate::runs_frame(study, &instances, &outcomes)?;
        let tally = evaluates.then(|| Tally::of(study, &instances, &outcomes));
        let mut tally_frame = tally.as_ref().map(|t| t.frame()).transpose()?;
        let mut alarms = detection::alarms_frame(study, &instances, &outcomes)?;
        match summaries.as_mut() {
            // The parts are stored in the growing final files only.
            Some(s) => {
                let encode = |df: &mut DataFrame| -> anyhow::Result<polars_buffer::Buffer<u8>> {
                    Ok(crate::results::pages::part_bytes(df, &table::min_max_pays)?.into())
                };
                let runs_bytes = encode(&mut part)?;
                let tally = match (tally, tally_frame.as_mut()) {
                    (Some(t), Some(f)) => Some((t, encode(f)?)),
                    _ => None,
                };
                let alarms = alarms.as_mut().map(encode).transpose()?;
                let parts = folder::ChunkParts { chunk: c, runs: (&part, runs_bytes), tally, alarms };
                let stored = s.push(parts)?.context("a whole run's final files grow with its parts")?;
                manifest.inline.push(stored);
            }
            None => {
                table::write_part(&mut part, &folder::part_path(out, c))?;
                if let Some(f) = tally_frame.as_mut() {
                    table::write_part(f, &folder::tally_part_path(out, c))?;
                }
                if let Some(a) = alarms.as_mut() {
                    table::write_part(a, &detection::alarms_part_path(out, c))?;
                }
            }
        }
        manifest.done.push(c);
        manifest.done.sort_unstable();
        saver.save(&manifest)
    };
    let mut stopped = false;
    let mut unwritten: Option<(u64, Vec<Instance>, Vec<Outcome>)> = None;
    for (i, &c) in todo.iter().enumerate() {
        if interrupted() || opts.stop_after.is_some_and(|n| i >= n) {
            stopped = true;
            break;
        }
        let t = Instant::now();
        let instances = expand(study, ranges[i].clone(), &pool);
        let previous = unwritten.take();
        let (simulated, written) = pool.install(|| {
            rayon::join(
                || {
                    let r = simulate(&prepared, &instances, &pool, &bar);
                    (r, t.elapsed().as_secs_f64())
                },
                || previous.map(&mut write).transpose(),
            )
        });
        written?;
        let ((outcomes, chunk_info), seconds) = match simulated {
            (Ok(r), s) => (r, s),
            (Err(e), _) => return Err(e),
        };
        sim_seconds += seconds;
        if chunk_info.is_some() {
            info = chunk_info;
        }
        unwritten = Some((c, instances, outcomes));
    }
    if let Some(last) = unwritten {
        write(last)?;
    }
    // Every chunk written is in the manifest on disk from here on.
    saver.finish()?;
    if stopped {
        bar.abandon();
        return Err(Interrupted { dir: out.display().to_string(), done: manifest.done.len(), total: own_total }.into());
    }
    bar.finish_and_clear();
    let computed = todo_instances as usize;
    if manifest.shard.1 > 1 {
        let note = format!(
            "shard {}/{} done ({} chunks); merge the shards with: scara-mc aggregate DIR... --out OUT",
            manifest.shard.0, manifest.shard.1, own_total
        );
        return Ok(RunReport {
            instances: computed,
            seconds: start.elapsed().as_secs_f64(),
            summary_text: String::new(),
            note,
        });
    }
    let parts: Vec<folder::PartRef> = (0..manifest.chunks).map(|c| manifest.part(out, c)).collect();
    let stored_inline = summaries.is_some();
    let (summary_text, tables_seconds) = write_results(study, &parts, out, opts.progress, summaries)?;
    if stored_inline {
        // The growing files are runs.parquet and alarms.parquet now.
        manifest.inline_file = Some("runs.parquet".into());
        manifest.alarms_inline_file = manifest.alarms_inline_file.as_ref().map(|_| detection::ALARMS.into());
        manifest.save(out)?;
    }
    // parts/ stays only where it holds parts (a resumed run's); removing a
    // folder with files in it fails, harmlessly.
    let _ = std::fs::remove_dir(out.join("parts"));
    let threads = pool.current_num_threads();
    let steps = computed as f64 * study.context.steps as f64;
    let mut meta = run_meta(study, &manifest, tables_seconds);
    meta["backend"] = opts.backend.name().into();
    meta["threads"] = threads.into();
    // This invocation's work: all chunks, or those a resume computed.
    meta["instances_computed"] = computed.into();
    meta["simulation_seconds"] = sim_seconds.into();
    meta["instance_steps_per_second"] = (if sim_seconds > 0.0 { steps / sim_seconds } else { 0.0 }).into();
    meta["prepare_seconds"] = prepare_seconds.into();
    // Start to finish, the final files included (run.json itself aside).
    meta["wall_seconds"] = start.elapsed().as_secs_f64().into();
    if let Some(gpu) = &info {
        meta["adapter"] = serde_json::to_value(&gpu.adapter)?;
        meta["dispatch"] = serde_json::to_value(&gpu.config)?;
        meta["gpu_seconds"] = serde_json::to_value(&gpu.timing)?;
    }
    let meta_text = serde_json::to_string_pretty(&meta)? + "\n";
    crate::io::write_atomic(&out.join("run.json"), meta_text.as_bytes())?;
    Ok(RunReport { instances: computed, seconds: start.elapsed().as_secs_f64(), summary_text, note: String::new() })
}

/// Saves a run's manifest after each chunk on a thread of its own, in
/// order, so that the sync each save waits for (8-11 ms per chunk measured
/// here) holds none of the pool's workers; saves that queue up behind a
/// slow one collapse into the latest.
struct ManifestSaver {
    tx: Option<std::sync::mpsc::SyncSender<folder::Manifest>>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<()>>>,
}

impl ManifestSaver {
    fn new(out: &Path) -> ManifestSaver {
        let (tx, rx) = std::sync::mpsc::sync_channel::<folder::Manifest>(4);
        let out = out.to_path_buf();
        let thread = std::thread::spawn(move || -> anyhow::Result<()> {
            while let Ok(mut m) = rx.recv() {
                while let Ok(newer) = rx.try_recv() {
                    m = newer;
                }
                m.save(&out)?;
            }
            Ok(())
        });
        ManifestSaver { tx: Some(tx), thread: Some(thread) }
    }

    fn save(&mut self, m: &folder::Manifest) -> anyhow::Result<()> {
        let Some(tx) = self.tx.as_ref() else { bail!("the manifest was saved for the last time already") };
        // Not sent: the thread stopped on an error; report it.
        if tx.send(m.clone()).is_ok() { Ok(()) } else { self.finish() }
    }

    /// Waits for the saves sent so far; the first error of any.
    fn finish(&mut self) -> anyhow::Result<()> {
        self.tx = None;
        match self.thread.take() {
            Some(t) => t.join().expect("the manifest thread does not panic"),
            None => Ok(()),
        }
    }
}

impl Drop for ManifestSaver {
    /// A run that fails still leaves its last manifest whole.
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

/// What every run.json says: the tool, the study and its chunking.
fn run_meta(study: &Study, manifest: &folder::Manifest, tables_seconds: f64) -> serde_json::Value {
    serde_json::json!({
        "tool": "scara-mc",
        "version": env!("CARGO_PKG_VERSION"),
        "git_commit": folder::GIT_COMMIT,
        "study": study.name,
        "seed": study.seed,
        "instances": study.instance_count(),
        "cells": study.cells.len(),
        "chunks": manifest.chunks,
        "chunk_size": manifest.chunk_size,
        "tables_seconds": tables_seconds,
    })
}

/// The final files from the parts (and traces from the study); returns the
/// printed summary (with the count of diverged runs) and the seconds it took.
pub fn write_results(
    study: &Study,
    parts: &[folder::PartRef],
    out: &Path,
    progress: bool,
    known: Option<folder::Summaries>,
) -> anyhow::Result<(String, f64)> {
    let t = Instant::now();
    // Long where the parts are read back (a resumed run, `aggregate`: about
    // 0.6 s per 10^6 instances on 2 cores): say so. A run that gathered the
    // summaries as it went has only footers left to write.
    let reads_parts = known.is_none() && parts.len() > 1;
    let bar = progress_bar(parts.len() as u64, progress && reads_parts, "parts into runs.parquet and the summary");
    let (summary, diverged) = folder::finalize(study, parts, out, &bar, known)?;
    bar.finish_and_clear();
    if study.trace > 0 {
        let instances: Vec<Instance> = (0..study.cells.len() as u32)
            .flat_map(|c| (0..study.trace).map(move |r| c * study.replicates + r))
            .map(|i| study.instance(i))
            .collect();
        let mut traces = crate::results::traces::trace_frame(study, &instances)?;
        table::write_parquet(&mut traces, &out.join("traces.parquet"))?;
    }
    let mut text = aggregate::format_summary(study, &summary)?;
    if diverged > 0 {
        text.push_str(&format!(
            "{diverged} of {} instances diverged (see `diverged_step` in runs.parquet); they are left out of the error means\n",
            study.instance_count()
        ));
    }
    Ok((text, t.elapsed().as_secs_f64()))
}

/// Merges shard folders (`--shard K/N` runs of one study) into `out`: the
/// same final files one uninterrupted run writes. Refuses shards of
/// different runs, a chunk present twice, and missing chunks, naming them.
pub fn aggregate_shards(dirs: &[PathBuf], out: &Path, force: bool, progress: bool) -> anyhow::Result<RunReport> {
    let start = Instant::now();
    if dirs.is_empty() {
        bail!("aggregate needs at least one shard folder");
    }
    let canon = |p: &Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
    if let Some(d) = dirs.iter().find(|d| canon(out).starts_with(canon(d))) {
        bail!(
            "--out {} is (inside) the shard folder {}: write the merged results elsewhere",
            out.display(),
            d.display()
        );
    }
    let manifests: Vec<folder::Manifest> =
        dirs.iter().map(|d| folder::Manifest::load(d)).collect::<anyhow::Result<_>>()?;
    let first = &manifests[0];
    for (d, m) in dirs.iter().zip(&manifests).skip(1) {
        if let Some(why) = first.mismatch(m) {
            bail!("{} and {} are not shards of one run: {why}", dirs[0].display(), d.display());
        }
    }
    let mut owner: Vec<Option<usize>> = vec![None; first.chunks as usize];
    for (i, m) in manifests.iter().enumerate() {
        for &c in &m.done {
            if !m.part(&dirs[i], c).exists() {
                bail!("{} lists chunk {c} as done but its part is missing; resume that shard", dirs[i].display());
            }
            if let Some(j) = owner[c as usize] {
                bail!(
                    "chunk {c} is in both {} (shard {}/{}) and {} (shard {}/{}): overlapping shards",
                    dirs[j].display(),
                    manifests[j].shard.0,
                    manifests[j].shard.1,
                    dirs[i].display(),
                    m.shard.0,
                    m.shard.1
                );
            }
            owner[c as usize] = Some(i);
        }
    }
    let missing: Vec<u64> = (0..first.chunks).filter(|&c| owner[c as usize].is_none()).collect();
    if !missing.is_empty() {
        let n = first.shard.1;
        let mut shards: Vec<u64> = missing.iter().map(|c| c % n + 1).collect();
        shards.sort_unstable();
        shards.dedup();
        let list: Vec<String> = missing.iter().take(10).map(|c| c.to_string()).collect();
        bail!(
            "{} of {} chunks are missing (chunks {}{}), from shard(s) {} of {n}: run or resume those shards, or name their folders",
            missing.len(),
            first.chunks,
            list.join(", "),
            if missing.len() > 10 { ", …" } else { "" },
            shards.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    // The study: from where it was read when the text still matches, else the shard's copy.
    let copy = dirs[0].join("study.toml");
    let path = if std::fs::read(&first.study_path).is_ok_and(|t| folder::sha256(&t) == first.study_sha256) {
        first.study_path.clone()
    } else {
        copy
    };
    let study = Study::load(&path).with_context(|| format!("loading the shards' study from {}", path.display()))?;
    if folder::weights_sha256(&study) != first.weights_sha256 {
        bail!("the weights {} loads now differ from those the shards ran with (SHA-256); restore them", path.display());
    }
    let study_text = std::fs::read(&path)?;
    if out.exists() && std::fs::read_dir(out)?.next().is_some() {
        if !force {
            bail!("{} is not empty; pass --force to replace what an earlier run wrote there", out.display());
        }
        folder::clear(out)?;
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let parts: Vec<folder::PartRef> = (0..first.chunks)
        .map(|c| {
            let i = owner[c as usize].expect("checked");
            manifests[i].part(&dirs[i], c)
        })
        .collect();
    let (summary_text, tables_seconds) = write_results(&study, &parts, out, progress, None)?;
    crate::io::write_atomic(&out.join("study.toml"), &study_text)?;
    let mut merged = first.clone();
    merged.shard = (1, 1);
    merged.done = (0..first.chunks).collect();
    // Its parts are in the sources.
    (merged.inline, merged.inline_file, merged.alarms_inline_file) = (Vec::new(), None, None);
    merged.sources = dirs.to_vec();
    merged.save(out)?;
    let mut meta = run_meta(&study, first, tables_seconds);
    meta["backend"] = first.backend.clone().into();
    meta["adapters"] = serde_json::to_value(manifests.iter().map(|m| m.adapter.clone()).collect::<Vec<_>>())?;
    meta["shards"] = serde_json::to_value(dirs)?;
    crate::io::write_atomic(&out.join("run.json"), (serde_json::to_string_pretty(&meta)? + "\n").as_bytes())?;
    Ok(RunReport {
        instances: study.instance_count(),
        seconds: start.elapsed().as_secs_f64(),
        summary_text,
        note: String::new(),
    })
}
