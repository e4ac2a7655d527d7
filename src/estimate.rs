//! What a run will cost, said before its first chunk: instance-steps, time
//! on the engine in use (timed on a probe of the study's own first
//! instances), disk for the output and for a resume, and peak memory; and
//! whether this machine has the disk and memory.

use std::path::Path;
use std::time::Instant;

use crate::engine::{Prepared, Tallying};
use crate::io::bytes;
use crate::model::instance::{Instance, Outcome};
use crate::results::folder::{EncodedChunk, PartKind};
use crate::results::tally::Tally;
use crate::results::{detection, runs};
use crate::study::Study;

/// Instances in the probe: enough to time the engine past its start-up.
const PROBE_CPU: u32 = 256;
const PROBE_GPU: u32 = 16_384;
/// Times the probe is simulated; the second fastest is kept.
const PROBE_TIMINGS: usize = 5;

/// Runs a cell may have for its summary columns to keep their values
/// exactly ([`crate::results::summary`]'s sketch); a larger cell buckets
/// them from the first run.
const SKETCH_EXACT: u64 = crate::results::stats::Sketch::EXACT_MAX as u64;
/// A bucket-form sketch: its page table (4096 pointers) and ten pages of
/// 512 counts (a column's values span a few binades).
const SKETCH_BUCKET_BYTES: u64 = 4096 * 8 + 10 * 512 * 8;

/// Memory the process holds whatever the study (binary, thread stacks,
/// polars' and the engine's tables): about 40 MB measured on the CPU
/// engines (docs/PERFORMANCE.md); a GPU's driver holds more.
const BASE_MEMORY_CPU: u64 = 40 << 20;
const BASE_MEMORY_GPU: u64 = 128 << 20;

/// What a run will do, as the estimate needs it.
#[derive(Clone, Copy, Debug)]
pub struct Plan {
    /// Instances this invocation computes, and the chunk size.
    pub todo: u64,
    pub chunk: u64,
    pub gpu: bool,
    /// Instances the engine simulates together (a short block is padded to
    /// it: the f32 engine's lanes), 1 where none are padded.
    pub block: u64,
    /// A resume (the done chunks' parts already there).
    pub resume: bool,
}

/// A run's cost, from a probe (recorded in run.json as `estimate`, beside
/// what the run took).
#[derive(Clone, Debug, serde::Serialize)]
pub struct Estimate {
    /// Instances and instance-steps this invocation computes.
    pub instances: u64,
    pub instance_steps: f64,
    /// Expected wall time (simulation at the probe's rate, plus a fifth for
    /// writing, as measured in docs/PERFORMANCE.md).
    pub seconds: f64,
    pub probe_instances: u32,
    /// The final files of the whole study.
    pub output_bytes: u64,
    /// Free disk the run needs: the output once (a fresh run stores its
    /// parts inside the final files); a resume the output and its new
    /// chunks' share of it again (their parts as files of their own beside
    /// those already there, then the final files made from them all).
    pub disk_bytes: u64,
    pub memory_bytes: u64,
}

impl Estimate {
    /// Times a probe of the study's first instances on `prepared` and
    /// sizes their parts.
    pub fn probe(study: &Study, prepared: &Prepared, pool: &rayon::ThreadPool, plan: Plan) -> anyhow::Result<Estimate> {
        let Plan { todo, chunk, gpu, block, resume } = plan;
        let total = study.instance_count() as u64;
        // At most a sixteenth of the study (64 instances at least, where it
        // has them): a small study would otherwise be simulated twice.
        let n = (if gpu { PROBE_GPU } else { PROBE_CPU }).min((total / 16).max(total.min(64)) as u32).max(1);
        let instances: Vec<Instance> = (0..n).map(|i| study.instance(i)).collect();
        // The second fastest of five timings: the first pays for the
        // workers' start and cold caches, and a probe of tens of ms is as
        // often preempted, sometimes for longer than one timing (the median
        // of three was off by 1.8x in two of three CI runs on a shared
        // 2-core VM), while the fastest alone is a best case the run does
        // not keep up.
        // The parts are sized from the outcomes' own alarms, so the probe
        // keeps them (and its tally is the host's).
        let tallying = Tallying { deadline: study.deadline, keep_alarms: true };
        let mut timings = Vec::with_capacity(PROBE_TIMINGS);
        let mut outcomes = Vec::new();
        for _ in 0..PROBE_TIMINGS {
            let t = Instant::now();
            outcomes = pool.install(|| prepared.run(&instances, Some(&tallying), &|_| {}))?.outcomes;
            timings.push(t.elapsed().as_secs_f64());
        }
        timings.sort_by(f64::total_cmp);
        let typical = timings[1];
        let rate = (n as f64 * study.context.steps as f64) / typical.max(1e-9);
        let sizes = PartSizes::of(study, &instances, &outcomes)?;
        // Chunks are cut within each block of a round's instance order.
        let chunks = crate::results::folder::chunk_count(&study.instance_blocks(), total, chunk);
        let output_bytes = sizes.output(study, total, chunk, chunks);
        // A fresh run keeps its parts inside the growing final files; a
        // resume writes its new chunks' parts beside the parts already
        // there, then the final files anew (those of an earlier finish
        // are already on the disk until they are replaced).
        let disk_bytes = match resume {
            false => output_bytes,
            true => output_bytes + (output_bytes as f64 * todo as f64 / total.max(1) as f64) as u64,
        };
        let instance_steps = todo as f64 * study.context.steps as f64;
        let todo_chunks = todo.div_ceil(chunk.max(1));
        // A chunk shorter than a block costs the whole block.
        let simulated = (todo_chunks * chunk.min(todo).div_ceil(block.max(1)) * block.max(1)).max(todo);
        Ok(Estimate {
            instances: todo,
            instance_steps,
            seconds: 1.2 * simulated as f64 * study.context.steps as f64 / rate
                + todo_chunks as f64 * sizes.chunk_seconds,
            probe_instances: n,
            output_bytes,
            disk_bytes,
            memory_bytes: memory(study, chunk.min(total), chunks, &sizes, gpu),
        })
    }

    /// What the machine lacks for this run, in words; None when it has both.
    pub fn shortfall(&self, out: &Path) -> Option<String> {
        let mut short = Vec::new();
        if let Some(free) = crate::io::free_disk(out).filter(|&f| f < self.disk_bytes) {
            short.push(format!(
                "{} free on the disk of {}, {} needed",
                bytes(free),
                out.display(),
                bytes(self.disk_bytes)
            ));
        }
        if let Some(free) = crate::io::available_memory().filter(|&f| f < self.memory_bytes) {
            short.push(format!("{} of memory available, about {} needed", bytes(free), bytes(self.memory_bytes)));
        }
        (!short.is_empty()).then(|| short.join("; "))
    }
}

impl std::fmt::Display for Estimate {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "estimate: about {} here for {} instances ({:.2e} instance-steps; timed on {} instances)\n          output about {}, free disk needed {}, peak memory about {}",
            duration(self.seconds),
            self.instances,
            self.instance_steps,
            self.probe_instances,
            bytes(self.output_bytes),
            bytes(self.disk_bytes),
            bytes(self.memory_bytes)
        )
    }
}

/// What a chunk's parts cost, from the probe's own parts encoded twice: all
/// of the probe as one chunk, and its first instance alone, so the part's
/// fixed cost (footers, labels, a tally's rows) is told from the cost per
/// instance.
struct PartSizes {
    /// Bytes of the runs and alarms parts per instance, and per chunk.
    per_instance: f64,
    /// Where a study keeps no rows and its cells sketch in bucket form: the
    /// most bytes one cell's state takes in a chunk, however many runs of
    /// it the chunk holds ([`state_cap`]).
    state_cap: Option<f64>,
    per_chunk: f64,
    /// Bytes of one cell's tally rows in a chunk's tally part.
    tally_per_cell: f64,
    /// Seconds a chunk costs whatever its size (encoding its parts; the
    /// manifest is saved on a thread of its own).
    chunk_seconds: f64,
    /// Columns of the runs frame, and settings per instance.
    columns: usize,
    settings: usize,
}

/// Bytes each chunk holds until the run ends: its manifest entry (in each
/// copy held at a time: the run's, the saver's queue of up to four, the one
/// being written), beside the footer of each of its parts, kept for the
/// final files' footers (about twice its encoded size once parsed).
const MANIFEST_BYTES_PER_CHUNK: f64 = 6.0 * 400.0;
const FOOTER_MEMORY_FACTOR: f64 = 2.0;

impl PartSizes {
    fn of(study: &Study, instances: &[Instance], outcomes: &[Outcome]) -> anyhow::Result<PartSizes> {
        let n = instances.len();
        let (all, all_tally, columns) = encoded_size(study, instances, outcomes)?;
        // A chunk's fixed cost is a few ms: timed five times and the least
        // kept (one timing is as often a cold cache or a preempted thread).
        let mut one = 0;
        let mut fastest = f64::INFINITY;
        for _ in 0..5 {
            let t = Instant::now();
            one = encoded_size(study, &instances[..1], &outcomes[..1])?.0;
            fastest = fastest.min(t.elapsed().as_secs_f64());
        }
        // The manifest is saved on a thread of its own, and copied for it
        // only when that thread waits for one: no cost per chunk here.
        let chunk_seconds = fastest;
        let per_instance = if n > 1 { (all as f64 - one as f64).max(0.0) / (n - 1) as f64 } else { one as f64 };
        let cells = instances.iter().map(|i| i.cell).collect::<std::collections::BTreeSet<_>>().len().max(1);
        let settings = outcomes.iter().map(|o| o.evaluated.len()).max().unwrap_or(0);
        Ok(PartSizes {
            per_instance,
            state_cap: state_cap(study, instances, outcomes)?,
            per_chunk: (one as f64 - per_instance).max(0.0),
            tally_per_cell: all_tally as f64 / cells as f64,
            chunk_seconds,
            columns,
            settings,
        })
    }

    /// Bytes of a chunk's parts beyond those per instance.
    fn chunk_bytes(&self, study: &Study, chunk: u64) -> f64 {
        self.per_chunk + self.tally_per_cell * cells_per_chunk(study, chunk)
    }

    /// The study's output in `chunks` chunks of `chunk` instances.
    fn output(&self, study: &Study, total: u64, chunk: u64, chunks: u64) -> u64 {
        let per_run = match self.state_cap {
            // The pieces of a cell in a chunk: at most one per chunk and
            // one more per cell boundary, each capped.
            Some(cap) => {
                let pieces = (chunks + study.cells.len() as u64 - 1) as f64;
                pieces * (self.per_instance * total as f64 / pieces).min(cap)
            }
            None => self.per_instance * total as f64,
        };
        (per_run + self.chunk_bytes(study, chunk) * chunks as f64) as u64
    }
}

/// Cells a chunk touches at most: those it fills and the two its ends fall
/// inside (a cell's replicates in a block are consecutive; the narrowest
/// block of a round's order has the most cells per chunk).
fn cells_per_chunk(study: &Study, chunk: u64) -> f64 {
    let narrowest = study.round_blocks().map(|b| b.len()).min().unwrap_or(1);
    (chunk / (narrowest as u64).max(1) + 2).min(study.cells.len() as u64) as f64
}

/// Bytes an encoded bucket (its key and count, postcard varints) takes.
const BUCKET_BYTES: f64 = 6.0;

/// The most bytes a cell's summary state takes in one chunk where the study
/// keeps no rows and its cells are larger than a sketch keeps exactly: each
/// column's sketch holds at most 512 buckets per binade its values span,
/// and the span is the probe's, widened by a binade each way. None for a
/// study with rows, or with cells of exact sketches (their state grows
/// with their runs).
fn state_cap(study: &Study, instances: &[Instance], outcomes: &[Outcome]) -> anyhow::Result<Option<f64>> {
    if study.write_runs() || study.replicates as u64 <= SKETCH_EXACT {
        return Ok(None);
    }
    let runs = runs::runs_frame(study, instances, outcomes)?;
    let mut buckets = 0.0;
    for name in crate::results::table::error_columns() {
        let values: Vec<f64> = runs.column(&name)?.f64()?.iter().flatten().filter(|x| x.is_finite()).collect();
        // Each sign its own binades, and the zero bucket.
        for side in [1.0, -1.0] {
            let exponents =
                values.iter().filter(|&&x| x * side > 0.0).map(|x| ((x.abs().to_bits() >> 52) & 0x7ff) as i64);
            if let (Some(lo), Some(hi)) = (exponents.clone().min(), exponents.max()) {
                buckets += 512.0 * (hi - lo + 3) as f64;
            }
        }
        buckets += 1.0;
    }
    Ok(Some(buckets * BUCKET_BYTES))
}

/// Bytes of the runs and alarms parts of `instances` as one chunk, bytes of
/// its tally part, and the runs frame's column count.
fn encoded_size(study: &Study, instances: &[Instance], outcomes: &[Outcome]) -> anyhow::Result<(u64, u64, usize)> {
    let mut runs = runs::runs_frame(study, instances, outcomes)?;
    let columns = runs.width();
    if !study.write_runs() {
        // What a study that keeps no rows stores: its cells' summary states.
        runs = crate::results::summary::SummaryTable::new(study).states_frame(&runs)?;
    }
    let mut tally =
        study.context.evaluate.as_ref().map(|_| Tally::of(study, instances, outcomes).frame()).transpose()?;
    let mut alarms = detection::alarms_frame(study, instances, outcomes)?;
    let mut frames = vec![(PartKind::Runs, &mut runs)];
    frames.extend(tally.as_mut().map(|f| (PartKind::Tally, f)));
    frames.extend(alarms.as_mut().map(|f| (PartKind::Alarms, f)));
    let encoded = EncodedChunk::encode(0, &(0..instances.len() as u32), frames)?;
    let size = |k: PartKind| encoded.parts.iter().find(|p| p.0 == k).map_or(0, |p| p.1.len() as u64);
    Ok((size(PartKind::Runs) + size(PartKind::Alarms), size(PartKind::Tally), columns))
}

/// Peak memory: the base; two chunks in memory (one simulating, one being
/// written: instances, outcomes with their evaluated alarms unless the GPU
/// counts the tally itself, and their
/// frames, about three times their encoded size); the summary's exact
/// values of the cells open at once (every cell in a round after the
/// first, [`Study::cells_recur`]); and what each chunk keeps to the end
/// (its manifest entry, its parts' footers).
fn memory(study: &Study, chunk: u64, chunks: u64, sizes: &PartSizes, gpu: bool) -> u64 {
    // Where the GPU counts a chunk's tally itself, no outcome keeps its alarms.
    let cells = cells_per_chunk(study, chunk) as u64;
    let on_device = gpu
        && !study.write_alarms
        && crate::engine::gpu_tally::surely_on_device(cells, sizes.settings, study.context.steps, chunk);
    let alarms = if on_device { 0 } else { sizes.settings };
    let in_memory = std::mem::size_of::<Instance>()
        + std::mem::size_of::<Outcome>()
        + alarms * std::mem::size_of::<crate::model::evaluate::EvalAlarm>();
    let per_chunk = 3.0 * sizes.chunk_bytes(study, chunk);
    let two_chunks = 2.0 * (chunk as f64 * (in_memory as f64 + 3.0 * sizes.per_instance) + per_chunk);
    let replicates = study.replicates as u64;
    // A round after the first holds every cell open to its end.
    let open_cells = match study.cells_recur() {
        true => study.cells.len() as u64,
        false => (chunk / replicates.max(1) + 2).min(study.cells.len() as u64),
    };
    // A cell of more than EXACT_MAX runs keeps its sketches in bucket form
    // from the first run: a page table and a few pages of counts each.
    let per_sketch = if replicates <= SKETCH_EXACT { replicates * 8 } else { SKETCH_BUCKET_BYTES };
    let sketch = open_cells * per_sketch * sizes.columns as u64;
    let kept = chunks as f64 * (MANIFEST_BYTES_PER_CHUNK + FOOTER_MEMORY_FACTOR * sizes.chunk_bytes(study, chunk));
    let base = if gpu { BASE_MEMORY_GPU } else { BASE_MEMORY_CPU };
    base + two_chunks as u64 + sketch + kept as u64
}

pub fn duration(s: f64) -> String {
    match s {
        s if s >= 2.0 * 86_400.0 => format!("{:.1} days", s / 86_400.0),
        s if s >= 2.0 * 3600.0 => format!("{:.1} h", s / 3600.0),
        s if s >= 120.0 => format!("{:.0} min", s / 60.0),
        s => format!("{s:.0} s"),
    }
}
