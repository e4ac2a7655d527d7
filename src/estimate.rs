//! What a run will cost, said before its first chunk: instance-steps, time
//! on the engine in use (timed on a probe of the study's own first
//! instances), disk for the output and for a resume, and peak memory; and
//! whether this machine has the disk and memory.

use std::path::Path;
use std::time::Instant;

use crate::engine::Prepared;
use crate::model::instance::{Instance, Outcome};
use crate::results::folder::{EncodedChunk, PartKind};
use crate::results::tally::Tally;
use crate::results::{aggregate, detection};
use crate::study::Study;

/// Instances in the probe: enough to time the engine past its start-up.
const PROBE_CPU: u32 = 256;
const PROBE_GPU: u32 = 16_384;

/// Values a summary column keeps exactly per cell before it buckets them
/// ([`crate::results::summary`]'s sketch).
const SKETCH_EXACT: u64 = 65_536;

/// Memory the process holds whatever the study (binary, thread stacks,
/// polars' and the engine's tables), measured at about 60 MB here.
const BASE_MEMORY: u64 = 128 << 20;

/// What a run will do, as the estimate needs it.
#[derive(Clone, Copy, Debug)]
pub struct Plan {
    /// Instances this invocation computes, and the chunk size.
    pub todo: u64,
    pub chunk: u64,
    pub gpu: bool,
    /// A resume (parts already there), and whether final files of an
    /// earlier finish are there too.
    pub resume: bool,
    pub finished_before: bool,
}

/// A run's cost, from a probe.
#[derive(Clone, Debug)]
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
    /// parts inside the final files); a resume twice (the parts as files of
    /// their own, and the final files made from them), three times where
    /// the final files of an earlier finish are still there.
    pub disk_bytes: u64,
    pub memory_bytes: u64,
}

impl Estimate {
    /// Times a probe of the study's first instances on `prepared` and
    /// sizes their parts.
    pub fn probe(study: &Study, prepared: &Prepared, pool: &rayon::ThreadPool, plan: Plan) -> anyhow::Result<Estimate> {
        let Plan { todo, chunk, gpu, resume, finished_before } = plan;
        let total = study.instance_count() as u64;
        // At most a sixteenth of the study (64 instances at least, where it
        // has them): a small study would otherwise be simulated twice.
        let n = (if gpu { PROBE_GPU } else { PROBE_CPU }).min((total / 16).max(total.min(64)) as u32).max(1);
        let instances: Vec<Instance> = (0..n).map(|i| study.instance(i)).collect();
        let t = Instant::now();
        let (outcomes, _) = pool.install(|| prepared.run(&instances, &|_| {}))?;
        let rate = (n as f64 * study.context.steps as f64) / t.elapsed().as_secs_f64().max(1e-9);
        let (per_instance, tally_bytes, columns) = part_sizes(study, &instances, &outcomes)?;
        let chunks = total.div_ceil(chunk.max(1));
        let output_bytes = (per_instance * total as f64) as u64 + tally_bytes * chunks;
        let disk_bytes = match (resume, finished_before) {
            (false, _) => output_bytes,
            (true, false) => 2 * output_bytes,
            (true, true) => 3 * output_bytes,
        };
        let instance_steps = todo as f64 * study.context.steps as f64;
        Ok(Estimate {
            instances: todo,
            instance_steps,
            seconds: 1.2 * instance_steps / rate,
            probe_instances: n,
            output_bytes,
            disk_bytes,
            memory_bytes: memory(study, chunk.min(total), per_instance, columns),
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
            "estimate: {} instances, {:.3e} instance-steps, about {} on this engine (timed on {} instances); output about {}, free disk needed {}; peak memory about {}",
            self.instances,
            self.instance_steps,
            duration(self.seconds),
            self.probe_instances,
            bytes(self.output_bytes),
            bytes(self.disk_bytes),
            bytes(self.memory_bytes)
        )
    }
}

/// Bytes per instance of the runs and alarm parts, bytes of one tally
/// part, and the runs frame's column count, from the probe's own parts.
fn part_sizes(study: &Study, instances: &[Instance], outcomes: &[Outcome]) -> anyhow::Result<(f64, u64, usize)> {
    let mut runs = aggregate::runs_frame(study, instances, outcomes)?;
    let columns = runs.width();
    let mut tally =
        study.context.evaluate.as_ref().map(|_| Tally::of(study, instances, outcomes).frame()).transpose()?;
    let mut alarms = detection::alarms_frame(study, instances, outcomes)?;
    let mut frames = vec![(PartKind::Runs, &mut runs)];
    frames.extend(tally.as_mut().map(|f| (PartKind::Tally, f)));
    frames.extend(alarms.as_mut().map(|f| (PartKind::Alarms, f)));
    let encoded = EncodedChunk::encode(0, &(0..instances.len() as u32), frames)?;
    let size = |k: PartKind| encoded.parts.iter().find(|p| p.0 == k).map_or(0, |p| p.1.len() as u64);
    let per_instance = (size(PartKind::Runs) + size(PartKind::Alarms)) as f64 / instances.len() as f64;
    Ok((per_instance, size(PartKind::Tally), columns))
}

/// Peak memory: the base, two chunks in memory (one simulating, one being
/// written: instances, outcomes and their frames, about three times their
/// encoded size), and the summary's exact values of the cells open at once.
fn memory(study: &Study, chunk: u64, per_instance: f64, columns: usize) -> u64 {
    let in_memory = std::mem::size_of::<Instance>() + std::mem::size_of::<Outcome>();
    let chunks = 2.0 * chunk as f64 * (in_memory as f64 + 3.0 * per_instance);
    let replicates = study.replicates as u64;
    let open_cells = (chunk / replicates.max(1) + 2).min(study.cells.len() as u64);
    let sketch = open_cells * replicates.min(SKETCH_EXACT) * columns as u64 * 8;
    BASE_MEMORY + chunks as u64 + sketch
}

pub fn bytes(b: u64) -> String {
    match b {
        b if b >= 1 << 30 => format!("{:.1} GB", b as f64 / (1u64 << 30) as f64),
        b if b >= 1 << 20 => format!("{:.0} MB", b as f64 / (1u64 << 20) as f64),
        b => format!("{:.0} kB", (b as f64 / 1024.0).ceil()),
    }
}

fn duration(s: f64) -> String {
    match s {
        s if s >= 2.0 * 86_400.0 => format!("{:.1} days", s / 86_400.0),
        s if s >= 2.0 * 3600.0 => format!("{:.1} h", s / 3600.0),
        s if s >= 120.0 => format!("{:.0} min", s / 60.0),
        s => format!("{s:.0} s"),
    }
}
