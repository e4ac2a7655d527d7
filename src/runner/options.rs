//! How a run is asked for: its options, the chunk size, the worker pool, and
//! the command line that resumes it.

use super::*;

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
    /// For a round of a `when_answered` run: the looks before it, kept in
    /// its fresh manifest ([`folder::Manifest::earlier_looks`]).
    pub earlier_looks: Vec<serde_json::Value>,
    /// For the first round of a `when_answered` run: the instances of
    /// every round to the most, over this round's, so that its estimate
    /// also says what the run takes if no round settles it.
    pub rounds_scale: Option<f64>,
    /// With `resume`, for a round of a `when_answered` run after the
    /// first: continue the folder's finished round into this larger one,
    /// its chunks kept and only the new replicates simulated.
    pub extend: bool,
    /// Keep the parts of a study that keeps no rows once its tables are
    /// published (a round, which the next continues).
    pub keep_parts: bool,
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
            extend: false,
            keep_parts: false,
            estimate: false,
            yes: false,
            quiet: false,
            earlier_looks: Vec::new(),
            rounds_scale: None,
        }
    }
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

/// A rayon pool with `threads` workers (0: one per core).
pub fn thread_pool(threads: usize) -> anyhow::Result<rayon::ThreadPool> {
    Ok(rayon::ThreadPoolBuilder::new().num_threads(threads).build()?)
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
