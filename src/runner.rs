//! Running a study on a backend (CPU f64, CPU f32 or GPU) and writing its
//! output folder.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use indicatif::{ProgressBar, ProgressStyle};

use crate::engine::{Backend, Engine, Prepared, gpu};
use crate::estimate::{Estimate, Plan};
use crate::io::{self, FolderLock, Publication};
use crate::model::detector::Rule;
use crate::model::instance::{Instance, Outcome};
use crate::results::finalize::{self, ChunkParts, Summaries};
use crate::results::folder::{self, EncodedChunk, PartKind};
use crate::results::ledger::{Contents, StudyFile};
use crate::results::tally::Tally;
use crate::results::{aggregate, detection};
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
    /// Instances per chunk (None: [`default_chunk`]; a resumed run keeps
    /// its folder's).
    pub chunk: Option<u64>,
    /// (K, N): run only shard K of N (1-based).
    pub shard: (u64, u64),
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Stop as if interrupted after this many chunks (tests of resume).
    pub stop_after: Option<usize>,
    /// Print an estimate of time, disk and memory before the first chunk,
    /// and refuse to start where the disk or memory is short.
    pub estimate: bool,
    /// Start even where the estimate says the disk or memory is short.
    pub yes: bool,
    /// Print nothing but errors (`run --quiet` prints only the answers).
    pub quiet: bool,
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
            estimate: false,
            yes: false,
            quiet: false,
        }
    }
}

/// What a finished run reports.
#[derive(Debug, Default)]
pub struct RunReport {
    pub instances: usize,
    pub seconds: f64,
    /// The printed summary; empty for a shard (its folder holds parts only).
    pub summary_text: String,
    pub note: String,
    /// Every warning of the run (the study's and the summary's), in full:
    /// `warnings::grouped` prints them, DIR/warnings.txt holds them.
    pub warnings: Vec<crate::results::warnings::Warning>,
    /// The cases that lose control in 5 % of runs or more, in words.
    pub lost_control: Vec<String>,
}

/// What [`write_results`] leaves for the terminal.
struct Written {
    summary_text: String,
    warnings: Vec<crate::results::warnings::Warning>,
    lost_control: Vec<String>,
    seconds: f64,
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

/// The command line that resumes the run `opts` describes, of `study`.
pub fn resume_command(study: &Study, opts: &RunOptions) -> String {
    let quote = |p: &Path| {
        let s = p.display().to_string();
        let plain = s.chars().all(|c| c.is_ascii_alphanumeric() || "/._-+=:,".contains(c));
        if plain { s } else { format!("'{}'", s.replace('\'', r"'\''")) }
    };
    let backend = match &opts.backend {
        Backend::Cpu(Engine::CpuF64) => "--backend cpu --precision f64".to_string(),
        Backend::Cpu(Engine::CpuF32) => "--backend cpu --precision f32".to_string(),
        Backend::Gpu(g) => format!("--backend gpu --adapter {}", quote(Path::new(&g.adapter.name))),
    };
    let shard = if opts.shard.1 > 1 { format!(" --shard {}/{}", opts.shard.0, opts.shard.1) } else { String::new() };
    format!("scara-mc run {} --out {} --resume {backend}{shard}", quote(&study.path), quote(&opts.out))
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

/// The most chunks a run may have: each keeps its parts' footers and its
/// manifest entry to the end (tens of kB), and the manifest is saved after
/// each.
pub const MAX_CHUNKS: u64 = 100_000;

/// Instances per chunk when the user names none: about as many as make
/// 2^24 instance-steps on the f64 engine, 2^27 on the f32 one and 2^32 on
/// a GPU (about 13 s, 10 s and, at the GPU's target rate, 1 s of a 2-core
/// machine's or one GPU's time: docs/PERFORMANCE.md), so a crash loses
/// seconds of work whatever the episode's length; at most 65,536 on the
/// CPU and 2^20 on a GPU (memory), at least 64; fewer where the study
/// evaluates many settings (a chunk's alarm rows, instances × settings,
/// stay near 4 million); never so small that the study has more than
/// [`MAX_CHUNKS`].
pub fn default_chunk(study: &Study, backend: &Backend) -> u64 {
    let (most, steps) = match backend {
        Backend::Cpu(Engine::CpuF64) => (65_536, 1u64 << 24),
        Backend::Cpu(Engine::CpuF32) => (65_536, 1 << 27),
        Backend::Gpu(_) => (1 << 20, 1 << 32),
    };
    let size = (steps / study.context.steps.max(1) as u64).clamp(64, most);
    let size = match &study.context.evaluate {
        Some(g) => {
            let settings =
                [Rule::Threshold, Rule::Classifier, Rule::Cusum].map(|r| g.len(r)).into_iter().max().unwrap_or(1);
            (size / settings.max(1) as u64 * 64).clamp(64.min(size), size)
        }
        None => size,
    };
    size.max((study.instance_count() as u64).div_ceil(MAX_CHUNKS))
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

/// Prepares the output folder (whose lock the caller holds): a fresh
/// manifest, or (with `resume`) the folder's own after checking that it is
/// the same run and that every part it lists is sound.
fn open_folder(study: &Study, opts: &RunOptions) -> anyhow::Result<folder::Manifest> {
    let out = &opts.out;
    let default_chunk = default_chunk(study, &opts.backend);
    let (k, n) = opts.shard;
    if n == 0 || k == 0 || k > n {
        bail!("--shard {k}/{n}: K must be in 1..=N");
    }
    if opts.chunk == Some(0) {
        bail!("--chunk must be at least 1");
    }
    let total = study.instance_count() as u64;
    if let Some(c) = opts.chunk.filter(|&c| total.div_ceil(c) > MAX_CHUNKS) {
        bail!(
            "--chunk {c} makes {} chunks of this study's {total} instances, more than {MAX_CHUNKS} (each keeps its footers and manifest entry to the end): use --chunk {} or more, or leave it out",
            total.div_ceil(c),
            total.div_ceil(MAX_CHUNKS)
        );
    }
    let mut fresh = folder::Manifest::new(study, opts.chunk.unwrap_or(default_chunk), opts.shard, opts.backend.name());
    if let Backend::Gpu(g) = &opts.backend {
        fresh.adapter = Some(serde_json::to_value(&g.adapter)?);
    }
    if opts.resume {
        return resume_folder(study, fresh, opts);
    }
    let contents = Contents::of(out, study)?;
    if contents.manifest.is_some() && !opts.force {
        bail!(
            "{} already holds a run; pass --resume to continue it, or --force to start over (it removes scara-mc's own files there, nothing else)",
            out.display()
        );
    }
    if !contents.foreign.is_empty() && !opts.force {
        bail!(
            "{} already holds files that are not scara-mc's ({}): choose an empty folder, or pass --force to run beside them (they are kept; --force removes only scara-mc's own files)",
            out.display(),
            contents.foreign_list()
        );
    }
    contents.check_study_place(out)?;
    // What a run killed before its first manifest left (an empty parts/, a
    // temporary file) goes without --force; with it, every file of the
    // tool's, known by name and by the manifest.
    if opts.force || contents.is_empty_enough() {
        contents.remove_own()?;
    }
    if opts.force && !contents.foreign.is_empty() {
        eprintln!("note: kept what is not scara-mc's in {}: {}", out.display(), contents.foreign_list());
    }
    fresh.study_copy = contents.study != StudyFile::TheStudy;
    io::create_own_dir(&out.join("parts"))?;
    Ok(fresh)
}

/// The folder's own manifest, for `--resume`: the same run (study text,
/// weights, seed, version, backend, shard), every listed part checked.
fn resume_folder(study: &Study, mut fresh: folder::Manifest, opts: &RunOptions) -> anyhow::Result<folder::Manifest> {
    let out = &opts.out;
    let (k, n) = opts.shard;
    if !out.join(folder::MANIFEST).exists() {
        bail!("{} holds no run to resume (no {}); run without --resume", out.display(), folder::MANIFEST);
    }
    let mut m = folder::Manifest::load(out)?;
    // The chunk size is the folder's; everything else must match.
    if let Some(c) = opts.chunk.filter(|&c| c != m.chunk_size) {
        eprintln!(
            "note: --chunk {c} is not used: the run in {} continues in its own chunks of {}",
            out.display(),
            m.chunk_size
        );
    }
    fresh.chunk_size = m.chunk_size;
    fresh.chunks = m.chunks;
    if let Some(why) = m.mismatch(&fresh) {
        bail!("cannot resume the run in {}: it differs from this one in {why}", out.display());
    }
    if m.shard != opts.shard {
        bail!(
            "cannot resume the run in {}: it is shard {}/{}, this is {k}/{n} (resume it with --shard {}/{})",
            out.display(),
            m.shard.0,
            m.shard.1,
            m.shard.0,
            m.shard.1
        );
    }
    // Every listed part is checked (SHA-256 and label) and becomes a
    // file of its own (this run writes the final files anew from the
    // parts); a part that fails, missing or damaged after a crash of
    // the machine, say, is computed again.
    io::create_own_dir(&out.join("parts"))?;
    for why in m.keep_sound_parts(out, &PartKind::of(study))? {
        eprintln!("note: computing a chunk again: {why}");
    }
    // Saved before the growing files that held the parts go.
    m.save(out)?;
    // What a killed run was writing (its final files grow under temporary names).
    folder::remove_temps(out)?;
    Ok(m)
}

/// Writes the run's copy of the study (the text parsed, hashed in the
/// manifest) where the folder has none of its own: never over the user's
/// study file, which then stands for it.
fn write_study_copy(study: &Study, manifest: &folder::Manifest, out: &Path) -> anyhow::Result<()> {
    let path = out.join("study.toml");
    let current = io::read_input(&path, io::MAX_STUDY_BYTES).ok();
    if manifest.study_copy && current.as_deref() != Some(study.source.as_bytes()) {
        io::write_atomic(&path, study.source.as_bytes())?;
    }
    Ok(())
}

/// How long a stop (SIGINT, SIGTERM) waits for the chunk in flight before
/// the process ends without it: 5 s, or SCARA_MC_STOP_GRACE_S.
fn stop_grace() -> Duration {
    let s = std::env::var("SCARA_MC_STOP_GRACE_S").ok().and_then(|s| s.parse::<f64>().ok());
    Duration::from_secs_f64(s.unwrap_or(5.0).max(0.0))
}

/// Bounds a stop: once SIGINT or SIGTERM has waited [`stop_grace`] for the
/// run to stop by itself at a chunk's end, this ends the process (exit
/// 130), dropping the chunk in flight. Its part is not in the manifest, so
/// the folder is left as a kill -9 leaves it, which a resume continues
/// (tests/resume.rs); however long a chunk takes, a stop takes seconds.
struct StopWatch {
    done: Arc<AtomicBool>,
}

impl StopWatch {
    fn start(message: String) -> StopWatch {
        let done = Arc::new(AtomicBool::new(false));
        let seen = done.clone();
        let grace = stop_grace();
        std::thread::spawn(move || {
            let mut since: Option<Instant> = None;
            while !seen.load(Ordering::SeqCst) {
                if interrupted() {
                    let t = *since.get_or_insert_with(Instant::now);
                    if t.elapsed() >= grace {
                        eprintln!("{message}");
                        // SAFETY: ends the process; the folder is as a kill leaves it, by design.
                        unsafe { libc::_exit(130) };
                    }
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        StopWatch { done }
    }
}

impl Drop for StopWatch {
    fn drop(&mut self) {
        self.done.store(true, Ordering::SeqCst);
    }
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
    let out = &opts.out;
    io::create_dir(out)?;
    // One writer per folder, from here until this function returns.
    let _lock = FolderLock::acquire(out, true)?;
    let finished_before = out.join("runs.parquet").exists();
    let manifest = open_folder(study, opts)?;
    let resume = resume_command(study, opts);
    let _stop = StopWatch::start(format!(
        "interrupted: the chunk in flight was dropped after waiting {:.0} s for it; the finished chunks are kept in {}. Resume with: {resume}",
        stop_grace().as_secs_f64(),
        out.display()
    ));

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
    let mut estimated = None;
    if opts.estimate && todo_instances > 0 {
        let gpu = matches!(opts.backend, Backend::Gpu(_));
        let chunk = manifest.chunk_size;
        let block = match opts.backend {
            Backend::Cpu(Engine::CpuF32) => crate::engine::simd::LANES as u64,
            _ => 1,
        };
        let plan = Plan { todo: todo_instances, chunk, gpu, block, resume: opts.resume, finished_before };
        let estimate = Estimate::probe(study, &prepared, &pool, plan)?;
        if !opts.quiet {
            eprintln!("{estimate}");
        }
        if let Some(short) = estimate.shortfall(out) {
            if !opts.yes {
                bail!(
                    "{short}: this run would not fit here. Free room, shrink the study (replicates, cells, or `[evaluate] alarms = false`), or pass --yes to start anyway"
                );
            }
            eprintln!("warning: {short}; starting anyway (--yes)");
        }
        estimated = Some(estimate);
    }
    // The manifest first: a copy is then always known to be the tool's.
    manifest.save(out)?;
    write_study_copy(study, &manifest, out)?;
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
    let mut summaries = if whole { Some(Summaries::new(study, Some(out))?) } else { None };
    if let Some((runs, alarms)) = summaries.as_ref().and_then(|s| s.file_names()) {
        (manifest.inline_file, manifest.alarms_inline_file) = (Some(runs), alarms);
    }
    let evaluates = study.context.evaluate.is_some();
    let mut write = |(c, instances, outcomes): (u64, Vec<Instance>, Vec<Outcome>)| -> anyhow::Result<()> {
        let mut runs = aggregate::runs_frame(study, &instances, &outcomes)?;
        let tally = evaluates.then(|| Tally::of(study, &instances, &outcomes));
        let mut tally_frame = tally.as_ref().map(|t| t.frame()).transpose()?;
        let mut alarms = detection::alarms_frame(study, &instances, &outcomes)?;
        let mut frames = vec![(PartKind::Runs, &mut runs)];
        frames.extend(tally_frame.as_mut().map(|f| (PartKind::Tally, f)));
        frames.extend(alarms.as_mut().map(|f| (PartKind::Alarms, f)));
        let mut encoded = EncodedChunk::encode(c, &manifest.range(c), frames)?;
        let sums = encoded.sums();
        match summaries.as_mut() {
            // The parts are stored in the growing final files only.
            Some(s) => {
                let runs_bytes = encoded.take(PartKind::Runs).context("a chunk has its runs part")?.into();
                let tally = tally.zip(encoded.take(PartKind::Tally)).map(|(t, b)| (t, b.into()));
                let alarms = encoded.take(PartKind::Alarms).map(Into::into);
                let parts = ChunkParts { chunk: c, runs: (&runs, runs_bytes), tally, alarms };
                let stored = s.push(parts)?.context("a whole run's final files grow with its parts")?;
                manifest.inline.push(stored);
            }
            None => encoded.write_files(out)?,
        }
        manifest.record(sums);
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
        // run.json's GPU record covers every chunk, not only the last.
        match (&mut info, chunk_info) {
            (Some(so_far), Some(more)) => so_far.absorb(more),
            (None, more) => info = more,
            (Some(_), None) => {}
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
        let (dir, done) = (out.display().to_string(), manifest.done.len());
        return Err(Interrupted { dir, done, total: own_total, resume }.into());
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
            note,
            ..Default::default()
        });
    }
    let parts: Vec<folder::PartRef> = (0..manifest.chunks).map(|c| manifest.part(out, c)).collect();
    let stored_inline = summaries.is_some();
    let mut publication = Publication::new();
    let written = write_results(study, &parts, out, opts.progress, summaries, &mut publication)
        .with_context(|| {
            format!("the final files were not written, and nothing was published; every finished chunk is kept. Once fixed, continue with: {resume}")
        })?;
    let threads = pool.current_num_threads();
    let steps = computed as f64 * study.context.steps as f64;
    let mut meta = run_meta(study, &manifest, written.seconds);
    meta["backend"] = opts.backend.name().into();
    meta["threads"] = threads.into();
    // This invocation's work: all chunks, or those a resume computed.
    meta["instances_computed"] = computed.into();
    meta["simulation_seconds"] = sim_seconds.into();
    meta["instance_steps_per_second"] = (if sim_seconds > 0.0 { steps / sim_seconds } else { 0.0 }).into();
    meta["prepare_seconds"] = prepare_seconds.into();
    // Start to finish, the final files included (run.json itself aside).
    meta["wall_seconds"] = start.elapsed().as_secs_f64().into();
    meta["publish_seconds"] = serde_json::to_value(publication.timing)?;
    if let Some(e) = &estimated {
        meta["estimate"] = serde_json::to_value(e)?;
    }
    if let Some(gpu) = &info {
        meta["adapter"] = serde_json::to_value(&gpu.adapter)?;
        meta["dispatch"] = serde_json::to_value(&gpu.config)?;
        meta["gpu_seconds"] = serde_json::to_value(&gpu.timing)?;
    }
    if let Backend::Gpu(g) = &opts.backend {
        // The estimate's probe compiles the pipelines the chunks then reuse.
        meta["gpu_compile_seconds_total"] = g.compile_seconds().into();
    }
    if stored_inline {
        // The growing files are runs.parquet and alarms.parquet once published.
        manifest.inline_file = Some("runs.parquet".into());
        manifest.alarms_inline_file = manifest.alarms_inline_file.as_ref().map(|_| detection::ALARMS.into());
    }
    publish_with_meta(publication, meta, out, &mut manifest, "run")?;
    // parts/ stays only where it holds parts (a resumed run's); removing a
    // folder with files in it fails, harmlessly.
    let _ = std::fs::remove_dir(out.join("parts"));
    Ok(RunReport {
        instances: computed,
        seconds: start.elapsed().as_secs_f64(),
        summary_text: written.summary_text,
        warnings: written.warnings,
        lost_control: written.lost_control,
        note: String::new(),
    })
}

/// Publishes the staged final files and run.json (`meta` with each staged
/// file's SHA-256 under `files`), run.json last, then records them all in
/// the manifest's ledger (run.json's SHA-256 included, so it is vouched
/// for by the manifest, not by itself) and saves it.
fn publish_with_meta(
    mut publication: Publication,
    mut meta: serde_json::Value,
    out: &Path,
    manifest: &mut folder::Manifest,
    by: &str,
) -> anyhow::Result<()> {
    let copy = manifest.study_copy.then(|| ("study.toml".to_string(), manifest.study_sha256.clone()));
    let files: serde_json::Map<String, serde_json::Value> =
        publication.staged().into_iter().chain(copy.clone()).map(|(name, sha)| (name, sha.into())).collect();
    meta["files"] = files.into();
    let text = serde_json::to_string_pretty(&meta)? + "\n";
    publication.write(&out.join(folder::RUN_JSON), text.as_bytes())?;
    let published = publication.commit()?;
    manifest.publish(published.into_iter().chain(copy), by, false);
    manifest.save(out)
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
                loop {
                    while let Ok(newer) = rx.try_recv() {
                        m = newer;
                    }
                    let t = Instant::now();
                    m.save(&out)?;
                    // The manifest grows by about 200 bytes a chunk: where
                    // saves get long, fewer of them (at most 1/20 of the time
                    // spent saving; the chunks done in between are saved
                    // together).
                    match wait_for(&rx, (20 * t.elapsed()).min(Duration::from_secs(2))) {
                        Ok(Some(newer)) => m = newer,
                        Ok(None) => break,
                        Err(Some(last)) => return last.save(&out),
                        Err(None) => return Ok(()),
                    }
                }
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

/// The latest value sent within `pause` (Err: the sender is gone, after
/// handing over what it sent).
fn wait_for<T>(rx: &std::sync::mpsc::Receiver<T>, pause: Duration) -> Result<Option<T>, Option<T>> {
    let end = Instant::now() + pause;
    let mut latest = None;
    loop {
        match rx.recv_timeout(end.saturating_duration_since(Instant::now())) {
            Ok(v) => latest = Some(v),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => return Ok(latest),
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return Err(latest),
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
        "control_period": study.context.ts,
        "instances": study.instance_count(),
        "cells": study.cells.len(),
        "chunks": manifest.chunks,
        "chunk_size": manifest.chunk_size,
        "tables_seconds": tables_seconds,
    })
}

/// The final files from the parts (and traces from the study), and
/// warnings.txt where there is a warning; returns the printed summary, the
/// warnings, the cases that lose control, and the seconds it took.
fn write_results(
    study: &Study,
    parts: &[folder::PartRef],
    out: &Path,
    progress: bool,
    known: Option<Summaries>,
    publication: &mut Publication,
) -> anyhow::Result<Written> {
    let t = Instant::now();
    // Long where the parts are read back (a resumed run, `aggregate`: about
    // 0.6 s per 10^6 instances on 2 cores): say so. A run that gathered the
    // summaries as it went has only footers left to write.
    let reads_parts = known.is_none() && parts.len() > 1;
    let bar = progress_bar(parts.len() as u64, progress && reads_parts, "parts into runs.parquet and the summary");
    let (summary, diverged) = finalize::finalize(study, parts, out, &bar, known, publication)?;
    bar.finish_and_clear();
    if study.trace > 0 {
        let instances: Vec<Instance> = (0..study.cells.len() as u32)
            .flat_map(|c| (0..study.trace).map(move |r| c * study.replicates + r))
            .map(|i| study.instance(i))
            .collect();
        let mut traces = crate::results::traces::trace_frame(study, &instances)?;
        publication.write(&out.join("traces.parquet"), &crate::results::table::parquet_bytes(&mut traces)?)?;
    }
    let mut summary_text = aggregate::format_summary(study, &summary)?;
    if diverged > 0 {
        summary_text.push_str(&format!(
            "{diverged} of {} runs lost control (`loss_of_control_prob` in summary.csv, `diverged_step` in runs.parquet)\n",
            study.instance_count()
        ));
    }
    let mut warnings = crate::results::warnings::of_study(study);
    warnings.extend(aggregate::summary_warnings(study, &summary)?);
    // Always written (empty without a warning): a finished folder has one layout.
    let text = crate::results::warnings::file_text(&warnings);
    publication.write(&out.join(folder::WARNINGS), text.as_bytes())?;
    let lost_control = aggregate::loss_of_control_lines(&summary)?;
    Ok(Written { summary_text, warnings, lost_control, seconds: t.elapsed().as_secs_f64() })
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
    // No shard may change while it is read (a shard still running is refused).
    let _reading: Vec<FolderLock> =
        dirs.iter().map(|d| FolderLock::acquire(d, false)).collect::<anyhow::Result<_>>()?;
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
    let study = shards_study(dirs, &manifests)?;
    if folder::weights_sha256(&study) != first.weights_sha256 {
        bail!(
            "the weights {} loads now differ from those the shards ran with (SHA-256); restore them",
            study.path.display()
        );
    }
    io::create_dir(out)?;
    let _writing = FolderLock::acquire(out, true)?;
    clear_aggregate_out(out, &study, force)?;
    let parts: Vec<folder::PartRef> = (0..first.chunks)
        .map(|c| {
            let i = owner[c as usize].expect("checked");
            manifests[i].part(&dirs[i], c)
        })
        .collect();
    let mut merged = first.clone();
    merged.shard = (1, 1);
    merged.done = (0..first.chunks).collect();
    merged.sums = parts.iter().filter_map(|p| p.sums.clone()).collect();
    // Its parts are in the sources.
    (merged.inline, merged.inline_file, merged.alarms_inline_file) = (Vec::new(), None, None);
    merged.sources = dirs.iter().map(|d| std::path::absolute(d).unwrap_or_else(|_| d.clone())).collect();
    merged.published.clear();
    merged.study_copy = !out.join("study.toml").exists();
    // Saved unpublished first: an aggregate killed while it publishes is
    // then known for what it is, and the next one replaces it.
    merged.save(out)?;
    write_study_copy(&study, &merged, out)?;
    // Every part is checked as it is read; one that fails stops the merge
    // before anything is published, naming its shard and chunk.
    let mut publication = Publication::new();
    let written = write_results(&study, &parts, out, progress, None, &mut publication)
        .context("nothing was written; resume the folder named below (`scara-mc run STUDY --out DIR --resume`, with its `--shard K/N`), which computes its damaged chunks again, then aggregate again")?;
    let mut meta = run_meta(&study, first, written.seconds);
    meta["backend"] = first.backend.clone().into();
    meta["adapters"] = serde_json::to_value(manifests.iter().map(|m| m.adapter.clone()).collect::<Vec<_>>())?;
    meta["shards"] = serde_json::to_value(dirs)?;
    publish_with_meta(publication, meta, out, &mut merged, "aggregate")?;
    Ok(RunReport {
        instances: study.instance_count(),
        seconds: start.elapsed().as_secs_f64(),
        summary_text: written.summary_text,
        warnings: written.warnings,
        lost_control: written.lost_control,
        note: String::new(),
    })
}

/// The study the shards ran, from the bytes that hash to their manifests'
/// SHA-256: a shard's copy (or, where the shards hold none, the file it was
/// read from), parsed with weights paths resolved beside the original study
/// file, from any working directory. A copy scara-mc wrote that was edited
/// since is refused, naming it.
fn shards_study(dirs: &[PathBuf], manifests: &[folder::Manifest]) -> anyhow::Result<Study> {
    let first = &manifests[0];
    let mut edited = Vec::new();
    let mut found: Option<(PathBuf, Vec<u8>)> = None;
    let copies = dirs.iter().zip(manifests).map(|(d, m)| (d.join("study.toml"), m.study_copy));
    for (path, is_copy) in copies.chain([(first.study_path.clone(), false)]) {
        match io::read_input(&path, io::MAX_STUDY_BYTES) {
            Ok(bytes) if io::sha256(&bytes) == first.study_sha256 => {
                found.get_or_insert((path, bytes));
            }
            Ok(_) if is_copy => edited.push(path.display().to_string()),
            _ => {}
        }
    }
    let good = found.as_ref().map(|(p, _)| format!(" (from {}, which matches)", p.display())).unwrap_or_default();
    if !edited.is_empty() {
        bail!(
            "{} changed since its shard ran: its SHA-256 is not the manifests' {}. aggregate merges the study the shards ran and nothing else: restore the copy{good}",
            edited.join(", "),
            first.study_sha256
        );
    }
    let Some((path, bytes)) = found else {
        bail!(
            "no copy of the study the shards ran is left: neither the shards' study.toml nor {} hashes to the manifests' SHA-256 {}",
            first.study_path.display(),
            first.study_sha256
        );
    };
    let text = String::from_utf8(bytes).with_context(|| format!("{} is not UTF-8 text", path.display()))?;
    let original = &first.study_path;
    let base_dir = original.parent().map(Path::to_path_buf).unwrap_or_default();
    let name = original.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    Study::parse(&text, &original.display().to_string(), &base_dir, &name)
        .with_context(|| format!("loading the shards' study from {}", path.display()))
}

/// Makes `out` ready for an aggregate: empty, or holding only an aggregate
/// that was stopped while it published (replaced, said so), or, with
/// `force`, cleared of scara-mc's own files (others are kept and named).
fn clear_aggregate_out(out: &Path, study: &Study, force: bool) -> anyhow::Result<()> {
    let contents = Contents::of(out, study)?;
    let stopped = contents.manifest.as_ref().is_some_and(|m| !m.is_published() && !m.sources.is_empty());
    let empty = contents.own.is_empty() && contents.foreign.is_empty() && contents.manifest.is_none();
    if !contents.foreign.is_empty() && !force {
        bail!(
            "{} holds files that are not scara-mc's ({}): choose an empty folder, or pass --force to merge beside them (they are kept)",
            out.display(),
            contents.foreign_list()
        );
    }
    if !(empty || stopped || force) {
        bail!(
            "{} is not empty; pass --force to replace what an earlier run or aggregate wrote there (nothing else is removed)",
            out.display()
        );
    }
    contents.check_study_place(out)?;
    if stopped {
        eprintln!(
            "note: {} holds an aggregate that was stopped before it finished publishing; it is made again",
            out.display()
        );
    }
    contents.remove_own()?;
    if !contents.foreign.is_empty() {
        eprintln!("note: kept what is not scara-mc's in {}: {}", out.display(), contents.foreign_list());
    }
    Ok(())
}
