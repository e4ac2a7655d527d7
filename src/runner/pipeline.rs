//! The run itself: chunks simulated and written in turn (the writing of one
//! beside the simulation of the next), the manifest saved as they finish,
//! and the final files and run.json published at the end.

use super::*;
use crate::study::Stop;

/// What [`write_results`] leaves for the terminal.
pub(super) struct Written {
    pub(super) summary_text: String,
    pub(super) warnings: Vec<crate::results::warnings::Warning>,
    pub(super) lost_control: Vec<String>,
    pub(super) seconds: f64,
    /// Where the parts copied into the final files lie in them.
    pub(super) copied: Option<Vec<crate::results::folder::InlinePart>>,
}

/// A bar on stderr counting `len` units named by `unit` (hidden unless `show`).
pub(super) fn progress_bar(len: u64, show: bool, unit: &str) -> ProgressBar {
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
    study: &Study,
    prepared: &Prepared,
    instances: &[Instance],
    pool: &rayon::ThreadPool,
    bar: &ProgressBar,
) -> anyhow::Result<Simulated> {
    let tallying = Tallying { deadline: study.deadline, keep_alarms: study.write_alarms };
    Ok(pool.install(|| prepared.run(instances, Some(&tallying), &|n| bar.inc(n as u64)))?)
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
        simulate(study, &prepared, &instances, &pool, &bar)?;
    }
    Ok(start.elapsed().as_secs_f64())
}

/// The instances of `range`, expanded from the study on the pool's workers.
pub(super) fn expand(study: &Study, range: std::ops::Range<u32>, pool: &rayon::ThreadPool) -> Vec<Instance> {
    use rayon::prelude::*;
    pool.install(|| range.into_par_iter().map(|i| study.instance(i)).collect())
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
    let pool = thread_pool(opts.threads)?;
    // The f32 tables are built once for every chunk of this run.
    let t_prepare = Instant::now();
    let prepared = opts.backend.prepare(&study.context)?;
    let prepare_seconds = t_prepare.elapsed().as_secs_f64();
    let plan = Plan {
        todo: todo_instances,
        chunk: manifest.chunk_size,
        gpu: matches!(opts.backend, Backend::Gpu(_)),
        block: if let Backend::Cpu(Engine::CpuF32) = opts.backend { crate::engine::simd::LANES as u64 } else { 1 },
        resume: opts.resume,
    };
    let estimated = estimate_run(study, opts, &prepared, &pool, plan)?;
    // The manifest first: a copy is then always known to be the tool's.
    manifest.save(out)?;
    write_study_copy(study, &manifest, out)?;
    let bar = progress_bar(todo_instances, opts.progress, "instances");
    let mut writer = ChunkWriter::new(study, out, manifest)?;
    let ran = run_chunks(study, opts, &prepared, &pool, &bar, &todo, &mut writer)?;
    let stored_inline = writer.summaries.as_ref().is_some_and(|s| s.file_names().is_some());
    let (mut manifest, summaries) = writer.finish()?;
    if ran.stopped {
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
            simulation_seconds: ran.sim_seconds,
            note,
            ..Default::default()
        });
    }
    let parts: Vec<folder::PartRef> = (0..manifest.chunks).map(|c| manifest.part(out, c)).collect();
    let mut publication = Publication::new();
    let written = write_results(study, &parts, out, opts.progress, summaries, &mut publication)
        .with_context(|| {
            format!("the final files were not written, and nothing was published; every finished chunk is kept. Once fixed, continue with: {resume}")
        })?;
    let mut meta = run_meta(study, &manifest, written.seconds);
    let times = RunTimes { computed, prepare_seconds, start, estimated: estimated.as_ref(), publication: &publication };
    add_run_record(&mut meta, study, opts, &pool, &ran, times)?;
    if stored_inline {
        // The growing files are runs.parquet and alarms.parquet once published.
        manifest.inline_file = Some("runs.parquet".into());
        manifest.alarms_inline_file = manifest.alarms_inline_file.as_ref().map(|_| detection::ALARMS.into());
    }
    // Parts copied from parts/ (a resumed run, a later round) are kept
    // once, where the published files hold them.
    let copied = written.copied.filter(|_| !stored_inline);
    if let Some(placed) = &copied {
        manifest.inline = placed.clone();
        manifest.inline_file = Some("runs.parquet".into());
        let alarms = placed.iter().any(|p| p.alarms.is_some());
        manifest.alarms_inline_file = alarms.then(|| detection::ALARMS.into());
    }
    publish_with_meta(publication, meta, out, &mut manifest, "run")?;
    if let Some(placed) = copied {
        remove_part_files(study, out, placed.iter().map(|p| p.chunk))?;
    }
    if !study.write_runs() && !opts.keep_parts {
        remove_state_parts(study, out, &mut manifest)?;
    }
    // parts/ stays only where it holds parts (a round's states, kept for
    // the next); removing a folder with files in it fails, harmlessly.
    let _ = std::fs::remove_dir(out.join("parts"));
    Ok(RunReport {
        instances: computed,
        seconds: start.elapsed().as_secs_f64(),
        simulation_seconds: ran.sim_seconds,
        summary_text: written.summary_text,
        warnings: written.warnings,
        lost_control: written.lost_control,
        note: String::new(),
    })
}

/// Removes a published run's parts where the study keeps no rows (`[output]
/// runs = false`): they hold each cell's summary state, as large as the rows
/// of a small cell, and the published tables say all they can. The manifest
/// records it first, so a folder is never left listing parts it lacks.
pub(super) fn remove_state_parts(study: &Study, out: &Path, manifest: &mut folder::Manifest) -> anyhow::Result<()> {
    manifest.parts_removed = true;
    manifest.save(out)?;
    remove_part_files(study, out, manifest.own_chunks())
}

/// Removes the files in parts/ of `chunks` (those there are).
fn remove_part_files(study: &Study, out: &Path, chunks: impl Iterator<Item = u64>) -> anyhow::Result<()> {
    for c in chunks {
        for kind in PartKind::of(study) {
            let path = kind.path(out, c);
            match std::fs::remove_file(&path) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io::explain(e, "removing", &path)),
                _ => {}
            }
        }
    }
    Ok(())
}

/// Output past which the estimate suggests a study keep no rows: 4 GB.
const ROWS_WORTH_A_NOTE: u64 = 4_000_000_000;

/// The estimate of time, disk and memory, printed before the chunks run
/// (unless `--quiet`); a run the machine is short for is refused unless
/// `--yes`. None where the run estimates nothing or has nothing to do.
fn estimate_run(
    study: &Study,
    opts: &RunOptions,
    prepared: &Prepared,
    pool: &rayon::ThreadPool,
    plan: Plan,
) -> anyhow::Result<Option<Estimate>> {
    if !opts.estimate || plan.todo == 0 {
        return Ok(None);
    }
    let estimate = Estimate::probe(study, prepared, pool, plan)?;
    // A later round of a `when_answered` run is priced by the look before
    // it (a resumed one is not); its estimate still guards the disk and
    // memory it needs.
    let later_round = !opts.earlier_looks.is_empty() && (!opts.resume || opts.extend);
    if !opts.quiet && !later_round {
        eprintln!("{estimate}");
        if study.write_runs() && estimate.output_bytes > ROWS_WORTH_A_NOTE {
            eprintln!(
                "          most of that output is a row per instance (runs.parquet); `[output] runs = false` keeps every table without them"
            );
        }
        if let Some(m) = opts.rounds_scale {
            eprintln!(
                "          every round to the most, if none settles the questions: about {}",
                crate::estimate::duration(estimate.seconds * m)
            );
        }
    }
    if let Some(short) = estimate.shortfall(&opts.out) {
        if !opts.yes {
            bail!(
                "{short}: this run would not fit here. Free room, shrink the study (replicates, cells, or `[evaluate] alarms = false`), or pass --yes to start anyway"
            );
        }
        eprintln!("warning: {short}; starting anyway (--yes)");
    }
    Ok(Some(estimate))
}

/// What the chunk loop leaves: the simulation's seconds, the GPU's record
/// of every chunk, and whether it stopped early (a signal, `stop_after`).
struct Ran {
    sim_seconds: f64,
    info: Option<gpu::RunInfo>,
    stopped: bool,
}

/// Simulates the chunks `todo` in turn, each finished chunk written by
/// `writer` while the next one simulates: both are jobs of the one worker
/// pool, so the writing fills the workers' gaps instead of competing with
/// them as a thread of its own would (one chunk in flight at most, so
/// memory stays bounded).
fn run_chunks(
    study: &Study,
    opts: &RunOptions,
    prepared: &Prepared,
    pool: &rayon::ThreadPool,
    bar: &ProgressBar,
    todo: &[u64],
    writer: &mut ChunkWriter,
) -> anyhow::Result<Ran> {
    let mut ran = Ran { sim_seconds: 0.0, info: None, stopped: false };
    let mut unwritten: Option<ChunkOutcomes> = None;
    for (i, &c) in todo.iter().enumerate() {
        if interrupted() || opts.stop_after.is_some_and(|n| i >= n) {
            ran.stopped = true;
            break;
        }
        let t = Instant::now();
        let instances = expand(study, writer.manifest.range(c), pool);
        let previous = unwritten.take();
        let (simulated, written) = pool.install(|| {
            rayon::join(
                || (simulate(study, prepared, &instances, pool, bar), t.elapsed().as_secs_f64()),
                || previous.map(|p| writer.write(p)).transpose(),
            )
        });
        written?;
        let (mut simulated, seconds) = (simulated.0?, simulated.1);
        let chunk_info = simulated.info.take();
        ran.sim_seconds += seconds;
        // run.json's GPU record covers every chunk, not only the last.
        match (&mut ran.info, chunk_info) {
            (Some(so_far), Some(more)) => so_far.absorb(more),
            (None, more) => ran.info = more,
            (Some(_), None) => {}
        }
        unwritten = Some((c, instances, simulated));
    }
    if let Some(last) = unwritten {
        writer.write(last)?;
    }
    Ok(ran)
}

/// A chunk's number, instances and outcomes (the device's tally with them,
/// where it counted one), waiting to be written.
type ChunkOutcomes = (u64, Vec<Instance>, Simulated);

/// Turns each finished chunk into its parts, records them in the manifest
/// and hands it to the saver thread.
struct ChunkWriter<'a> {
    study: &'a Study,
    out: &'a Path,
    manifest: folder::Manifest,
    saver: ManifestSaver,
    /// A run that writes every part of the study itself, in order, also
    /// summarises each cell as its rows go by and stores the parts in the
    /// growing final files; the final files then need no second reading of
    /// the parts.
    summaries: Option<Summaries<'a>>,
}

impl<'a> ChunkWriter<'a> {
    fn new(study: &'a Study, out: &'a Path, mut manifest: folder::Manifest) -> anyhow::Result<ChunkWriter<'a>> {
        let whole = manifest.done.is_empty() && manifest.shard.1 == 1;
        let summaries = if whole { Some(Summaries::new(study, Some(out))?) } else { None };
        if let Some((runs, alarms)) = summaries.as_ref().and_then(|s| s.file_names()) {
            (manifest.inline_file, manifest.alarms_inline_file) = (Some(runs), alarms);
        }
        Ok(ChunkWriter { study, out, manifest, saver: ManifestSaver::new(out), summaries })
    }

    fn write(&mut self, (c, instances, simulated): ChunkOutcomes) -> anyhow::Result<()> {
        let study = self.study;
        // The device's tally where it counted one, else the host's count of the alarms.
        let tally = study.context.evaluate.is_some().then(|| match &simulated.tally {
            Some(device) => Tally::from_device(device),
            None => Tally::of(study, &instances, &simulated.outcomes),
        });
        let outcomes = simulated.outcomes;
        let mut runs = runs::runs_frame(study, &instances, &outcomes)?;
        // A study that keeps no rows stores its cells' summary states instead.
        let mut states = (!study.write_runs()).then(|| SummaryTable::new(study).states_frame(&runs)).transpose()?;
        let mut tally_frame = tally.as_ref().map(|t| t.frame()).transpose()?;
        let mut alarms = detection::alarms_frame(study, &instances, &outcomes)?;
        let mut sample = study.sample_runs().map(|n| runs::first_replicates(&runs, n)).transpose()?;
        let runs_part = match states.as_mut() {
            Some(states) => states,
            None => &mut runs,
        };
        let mut frames = vec![(PartKind::Runs, runs_part)];
        frames.extend(tally_frame.as_mut().map(|f| (PartKind::Tally, f)));
        frames.extend(alarms.as_mut().map(|f| (PartKind::Alarms, f)));
        frames.extend(sample.as_mut().map(|f| (PartKind::Sample, f)));
        let mut encoded = EncodedChunk::encode(c, &self.manifest.range(c), frames)?;
        let sums = encoded.sums();
        match self.summaries.as_mut() {
            // The parts are stored in the growing final files only, where
            // there are any (a study that keeps no rows has none).
            Some(s) => {
                let grows = s.file_names().is_some();
                if !grows {
                    encoded.write_files(self.out)?;
                }
                let runs_bytes = encoded.take(PartKind::Runs).context("a chunk has its runs part")?.into();
                let tally = tally.zip(encoded.take(PartKind::Tally)).map(|(t, b)| (t, b.into()));
                let alarms = encoded.take(PartKind::Alarms).map(Into::into);
                let parts = ChunkParts { chunk: c, runs: (&runs, runs_bytes), states: states.as_ref(), tally, alarms };
                match s.push(parts)? {
                    Some(stored) => self.manifest.inline.push(stored),
                    None if grows => bail!("a whole run's final files grow with its parts"),
                    None => {}
                }
            }
            None => encoded.write_files(self.out)?,
        }
        self.manifest.record(sums);
        self.saver.save(&self.manifest)
    }

    /// The manifest, saved with every chunk written (on disk from here
    /// on), and the summaries of a whole run.
    fn finish(mut self) -> anyhow::Result<(folder::Manifest, Option<Summaries<'a>>)> {
        self.saver.finish(&self.manifest)?;
        Ok((self.manifest, self.summaries))
    }
}

/// The times and sizes run.json records of this invocation.
struct RunTimes<'a> {
    computed: usize,
    prepare_seconds: f64,
    start: Instant,
    estimated: Option<&'a Estimate>,
    publication: &'a Publication,
}

/// What run.json adds to [`run_meta`] for a run: the backend, threads and
/// this invocation's work and times, the estimate, and the GPU's record.
fn add_run_record(
    meta: &mut serde_json::Value,
    study: &Study,
    opts: &RunOptions,
    pool: &rayon::ThreadPool,
    ran: &Ran,
    t: RunTimes,
) -> anyhow::Result<()> {
    let steps = t.computed as f64 * study.context.steps as f64;
    meta["backend"] = opts.backend.name().into();
    meta["threads"] = pool.current_num_threads().into();
    // This invocation's work: all chunks, or those a resume computed.
    meta["instances_computed"] = t.computed.into();
    meta["simulation_seconds"] = ran.sim_seconds.into();
    meta["instance_steps_per_second"] = (if ran.sim_seconds > 0.0 { steps / ran.sim_seconds } else { 0.0 }).into();
    meta["prepare_seconds"] = t.prepare_seconds.into();
    // Start to finish, the final files included (run.json itself aside).
    meta["wall_seconds"] = t.start.elapsed().as_secs_f64().into();
    meta["publish_seconds"] = serde_json::to_value(t.publication.timing)?;
    if let Some(e) = t.estimated {
        meta["estimate"] = serde_json::to_value(e)?;
    }
    if let Some(gpu) = &ran.info {
        meta["adapter"] = serde_json::to_value(&gpu.adapter)?;
        meta["dispatch"] = serde_json::to_value(&gpu.config)?;
        meta["gpu_seconds"] = serde_json::to_value(&gpu.timing)?;
        meta["gpu_readback_bytes"] = serde_json::to_value(gpu.readback)?;
    }
    if let Backend::Gpu(g) = &opts.backend {
        // The estimate's probe compiles the pipelines the chunks then reuse.
        meta["gpu_compile_seconds_total"] = g.compile_seconds().into();
    }
    Ok(())
}

/// Publishes the staged final files and run.json (`meta` with each staged
/// file's checksum under `files`), run.json last, then records them all in
/// the manifest's ledger (run.json's checksum included, so it is vouched
/// for by the manifest, not by itself) and saves it.
pub(super) fn publish_with_meta(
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
pub(super) struct ManifestSaver {
    tx: Option<std::sync::mpsc::SyncSender<folder::Manifest>>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<()>>>,
    /// Set by the saver while it waits for a manifest: only then is one
    /// cloned and sent (a clone is O(chunks); one per chunk made a run of
    /// 4,000 one-instance chunks quadratic).
    idle: Arc<AtomicBool>,
    /// Chunks recorded since the manifest last sent.
    unsent: bool,
}

impl ManifestSaver {
    pub(super) fn new(out: &Path) -> ManifestSaver {
        let (tx, rx) = std::sync::mpsc::sync_channel::<folder::Manifest>(4);
        let out = out.to_path_buf();
        let idle = Arc::new(AtomicBool::new(true));
        let waiting = idle.clone();
        let thread = std::thread::spawn(move || -> anyhow::Result<()> {
            while let Ok(mut m) = rx.recv() {
                waiting.store(false, Ordering::SeqCst);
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
                waiting.store(true, Ordering::SeqCst);
            }
            Ok(())
        });
        ManifestSaver { tx: Some(tx), thread: Some(thread), idle, unsent: false }
    }

    /// Hands `m` to the saver if it is waiting for one; otherwise it is
    /// sent with a later chunk, or by [`ManifestSaver::finish`].
    pub(super) fn save(&mut self, m: &folder::Manifest) -> anyhow::Result<()> {
        self.unsent = true;
        if self.idle.load(Ordering::SeqCst) { self.send(m) } else { Ok(()) }
    }

    fn send(&mut self, m: &folder::Manifest) -> anyhow::Result<()> {
        let Some(tx) = self.tx.as_ref() else { bail!("the manifest was saved for the last time already") };
        self.unsent = false;
        // Not sent: the thread stopped on an error; report it.
        if tx.send(m.clone()).is_ok() { Ok(()) } else { self.close() }
    }

    /// Saves `m`, the final manifest, if the saver has not had it, and waits
    /// for the saves; the first error of any.
    pub(super) fn finish(&mut self, m: &folder::Manifest) -> anyhow::Result<()> {
        if self.unsent {
            self.send(m)?;
        }
        self.close()
    }

    fn close(&mut self) -> anyhow::Result<()> {
        self.tx = None;
        match self.thread.take() {
            Some(t) => t.join().expect("the manifest thread does not panic"),
            None => Ok(()),
        }
    }
}

/// The latest value sent within `pause` (Err: the sender is gone, after
/// handing over what it sent).
pub(super) fn wait_for<T>(rx: &std::sync::mpsc::Receiver<T>, pause: Duration) -> Result<Option<T>, Option<T>> {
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
        let _ = self.close();
    }
}

/// What every run.json says: the tool, the study and its chunking.
pub(super) fn run_meta(study: &Study, manifest: &folder::Manifest, tables_seconds: f64) -> serde_json::Value {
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
        // The rows runs.parquet keeps ([output] runs).
        "runs_rows": match study.rows {
            Rows::All => serde_json::json!("all"),
            Rows::Sample(n) => serde_json::json!({ "sample": n }),
            Rows::None => serde_json::json!("none"),
        },
        "tables_seconds": tables_seconds,
        // A round of a `when_answered` run: which, of how many replicates
        // per cell (rounds.json, written after its look, says where the
        // run stopped and when each decision settled).
        "round": match &study.stop {
            Stop::WhenAnswered { rounds } => serde_json::json!({
                "number": study.earlier_rounds.len() + 1,
                "replicates": study.replicates,
                "rounds": rounds,
            }),
            Stop::AtReplicates => serde_json::Value::Null,
        },
    })
}

/// The final files from the parts (and traces from the study), and
/// warnings.txt where there is a warning; returns the printed summary, the
/// warnings, the cases that lose control, and the seconds it took.
pub(super) fn write_results(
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
    let finalize::Finalized { summary, diverged, copied } =
        finalize::finalize(study, parts, out, &bar, known, publication)?;
    bar.finish_and_clear();
    if study.trace > 0 {
        let instances: Vec<Instance> = (0..study.cells.len() as u32)
            .flat_map(|c| (0..study.trace).map(move |r| study.index_of(c, r)))
            .map(|i| study.instance(i))
            .collect();
        let mut traces = crate::results::traces::trace_frame(study, &instances)?;
        publication.write(&out.join("traces.parquet"), &crate::results::table::parquet_bytes(&mut traces)?)?;
    }
    let mut summary_text = aggregate::format_summary(study, &summary)?;
    if diverged > 0 {
        let step = match study.rows {
            Rows::All => ", `diverged_step` in runs.parquet",
            Rows::Sample(_) => ", `diverged_step` in runs.parquet for the sampled runs",
            Rows::None => "",
        };
        summary_text.push_str(&format!(
            "{diverged} of {} runs lost control (`loss_of_control_prob` in summary.csv{step})\n",
            study.instance_count()
        ));
    }
    let mut warnings = crate::results::warnings::of_study(study);
    warnings.extend(aggregate::summary_warnings(study, &summary)?);
    // Always written (empty without a warning): a finished folder has one layout.
    let text = crate::results::warnings::file_text(&warnings);
    publication.write(&out.join(folder::WARNINGS), text.as_bytes())?;
    let lost_control = aggregate::loss_of_control_lines(&summary)?;
    Ok(Written { summary_text, warnings, lost_control, seconds: t.elapsed().as_secs_f64(), copied })
}
