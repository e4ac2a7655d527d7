//! A study's output folder as a set of chunks: `parts/runs-NNNNNN.parquet`
//! (one per chunk of instances, written as it completes), `manifest.json`
//! (what ran, with what, and which chunks are done) and, once every chunk
//! is there, the final `runs.parquet` and summaries, built by streaming the
//! parts in order so memory stays bounded whatever the study's size.
//!
//! Every file is written atomically (temporary file, fsync, rename): an
//! interruption leaves whole parts and a manifest that lists only parts that
//! exist. The final files depend only on the parts, so a resumed run, or
//! shards merged by `aggregate`, give the same bytes as one uninterrupted run.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use polars::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::results::{aggregate, detection};
use crate::study::Study;

pub const MANIFEST: &str = "manifest.json";
const FORMAT: &str = "scara-mc-output";

/// The commit this binary was built from (build.rs).
pub const GIT_COMMIT: &str = env!("SCARA_MC_GIT_COMMIT");

/// What an output folder holds and how it was made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub tool_version: String,
    pub git_commit: String,
    pub study: String,
    /// Where the study file was read from, and the SHA-256 of its text.
    pub study_path: PathBuf,
    pub study_sha256: String,
    /// SHA-256 of the nets the study loaded (predictors, then classifiers):
    /// a weights file changed behind a study's back is caught too.
    #[serde(default)]
    pub weights_sha256: String,
    pub seed: u64,
    pub instances: u64,
    pub chunk_size: u64,
    pub chunks: u64,
    /// (K, N): this folder runs the chunks c with c mod N = K − 1.
    pub shard: (u64, u64),
    pub backend: String,
    pub adapter: Option<serde_json::Value>,
    /// Chunks whose part is written, ascending.
    pub done: Vec<u64>,
    /// For a folder made by `aggregate`: the shard folders its parts are in.
    #[serde(default)]
    pub sources: Vec<PathBuf>,
}

impl Manifest {
    pub fn new(study: &Study, study_text: &[u8], chunk_size: u64, shard: (u64, u64), backend: &str) -> Manifest {
        let instances = study.instance_count() as u64;
        Manifest {
            format: FORMAT.into(),
            tool_version: env!("CARGO_PKG_VERSION").into(),
            git_commit: GIT_COMMIT.into(),
            study: study.name.clone(),
            study_path: study.path.clone(),
            study_sha256: sha256(study_text),
            weights_sha256: weights_sha256(study),
            seed: study.seed,
            instances,
            chunk_size,
            chunks: instances.div_ceil(chunk_size.max(1)),
            shard,
            backend: backend.into(),
            adapter: None,
            done: Vec::new(),
            sources: Vec::new(),
        }
    }

    /// The chunks this folder is responsible for.
    pub fn own_chunks(&self) -> impl Iterator<Item = u64> + '_ {
        (0..self.chunks).filter(|c| c % self.shard.1 == self.shard.0 - 1)
    }

    /// The instance indices of chunk `c`.
    pub fn range(&self, c: u64) -> std::ops::Range<u32> {
        let start = c * self.chunk_size;
        start as u32..((c + 1) * self.chunk_size).min(self.instances) as u32
    }

    pub fn load(dir: &Path) -> anyhow::Result<Manifest> {
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let m: Manifest =
            serde_json::from_str(&text).with_context(|| format!("{}: not a scara-mc manifest", path.display()))?;
        if m.format != FORMAT {
            bail!("{}: format `{}`, expected `{FORMAT}`", path.display(), m.format);
        }
        if m.chunk_size == 0
            || m.shard.1 == 0
            || m.shard.0 == 0
            || m.shard.0 > m.shard.1
            || m.done.iter().any(|&c| c >= m.chunks)
        {
            bail!(
                "{}: inconsistent chunking or shard (chunk size {}, shard {}/{}, done chunks beyond {})",
                path.display(),
                m.chunk_size,
                m.shard.0,
                m.shard.1,
                m.chunks
            );
        }
        Ok(m)
    }

    pub fn save(&self, dir: &Path) -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(self)? + "\n";
        crate::io::write_atomic(&dir.join(MANIFEST), text.as_bytes())?;
        Ok(())
    }

    /// Why `other` cannot continue or join this run: every field that
    /// differs, named; None when they agree.
    pub fn mismatch(&self, other: &Manifest) -> Option<String> {
        let mut diffs = Vec::new();
        let mut check = |what: &str, a: String, b: String| {
            if a != b {
                diffs.push(format!("{what}: {a} here, {b} there"));
            }
        };
        check("study file (SHA-256)", self.study_sha256.clone(), other.study_sha256.clone());
        check("weights (SHA-256)", self.weights_sha256.clone(), other.weights_sha256.clone());
        check("seed", self.seed.to_string(), other.seed.to_string());
        check("tool version", self.tool_version.clone(), other.tool_version.clone());
        check("git commit", self.git_commit.clone(), other.git_commit.clone());
        check("instances", self.instances.to_string(), other.instances.to_string());
        check("chunk size", self.chunk_size.to_string(), other.chunk_size.to_string());
        check("backend", self.backend.clone(), other.backend.clone());
        // Two GPU models may round sin/cos differently: their parts would not mix.
        let adapter = |m: &Manifest| {
            m.adapter.as_ref().map_or("none".to_string(), |a| format!("{} [{}]", a["name"], a["driver"]))
        };
        check("GPU adapter", adapter(self), adapter(other));
        (!diffs.is_empty()).then(|| diffs.join("; "))
    }
}

/// The SHA-256 of every net a study uses, in its context's order.
pub fn weights_sha256(study: &Study) -> String {
    let mut h = Sha256::new();
    for p in &study.context.predictors {
        h.update(serde_json::to_vec(p).expect("weights serialise"));
    }
    for c in &study.context.classifiers {
        h.update(serde_json::to_vec(c).expect("weights serialise"));
    }
    hex(&h.finalize())
}

pub fn sha256(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

pub fn part_path(dir: &Path, chunk: u64) -> PathBuf {
    dir.join("parts").join(format!("runs-{chunk:06}.parquet"))
}

/// The files a run writes into its folder (what `--force` clears).
pub const OWN_FILES: [&str; 14] = [
    MANIFEST,
    "runs.parquet",
    detection::ALARMS,
    detection::DETECTION,
    detection::DETECTION_CSV,
    "calibration.csv",
    "summary.parquet",
    "summary.csv",
    "traces.parquet",
    "study.toml",
    "run.json",
    "power.csv",
    "report.html",
    "figures",
];

/// Whether `name` is a file or folder this tool writes (temporary files included).
pub fn is_own(name: &str) -> bool {
    OWN_FILES.contains(&name) || name == "parts" || is_temp(name)
}

/// A temporary file of an atomic write ([`crate::io::write_atomic`], finalize).
pub fn is_temp(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp")
}

/// Removes what an earlier run wrote (its parts and temporary files
/// included); other files stay.
pub fn clear(dir: &Path) -> anyhow::Result<()> {
    for e in std::fs::read_dir(dir)? {
        let name = e?.file_name().to_string_lossy().into_owned();
        if is_temp(&name) {
            std::fs::remove_file(dir.join(&name)).with_context(|| format!("removing {name}"))?;
        }
    }
    for name in OWN_FILES.iter().chain(&["parts"]) {
        let p = dir.join(name);
        if p.is_dir() {
            std::fs::remove_dir_all(&p).with_context(|| format!("removing {}", p.display()))?;
        } else if p.exists() {
            std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    Ok(())
}

/// Writes the final files into `out` from the parts, in chunk order:
/// `runs.parquet` (one row group per part), `summary.parquet` and
/// `summary.csv` (cells are contiguous in instance order, so each is
/// summarised as soon as its last part has been read), and, when the study
/// evaluates settings in one pass, `alarms.parquet`, `detection.parquet` and
/// `detection.csv` from the alarm parts beside them. Returns the summary
/// and the number of diverged runs.
pub fn finalize(
    study: &Study,
    parts: &[PathBuf],
    out: &Path,
    bar: &indicatif::ProgressBar,
) -> anyhow::Result<(DataFrame, usize)> {
    let mut diverged = 0usize;
    let mut count = |part: &DataFrame| -> anyhow::Result<()> {
        diverged += part.column("diverged")?.bool()?.sum().unwrap_or(0) as usize;
        bar.inc(1);
        Ok(())
    };
    let mut summary =
        merge_parts(parts, &out.join("runs.parquet"), None, &|rows| aggregate::summary_frame(study, rows), &mut count)?;
    aggregate::add_excess_detection(&mut summary, study, &[])?;
    aggregate::write_parquet(&mut summary, &out.join("summary.parquet"))?;
    aggregate::write_csv(&mut summary, &out.join("summary.csv"))?;
    if study.context.evaluate.is_some() {
        let alarm_parts: Vec<PathBuf> = parts
            .iter()
            .map(|p| {
                p.with_file_name(p.file_name().expect("a part file").to_string_lossy().replacen("runs-", "alarms-", 1))
            })
            .collect();
        let mut detection = merge_parts(
            &alarm_parts,
            &out.join(detection::ALARMS),
            Some(&detection::ALARM_COLUMNS),
            &|rows| detection::detection_frame(study, rows),
            &mut |_| Ok(()),
        )?;
        aggregate::add_excess_detection(&mut detection, study, &detection::SETTING_KEYS)?;
        aggregate::write_parquet(&mut detection, &out.join(detection::DETECTION))?;
        aggregate::write_csv(&mut detection, &out.join(detection::DETECTION_CSV))?;
    }
    Ok((summary, diverged))
}

/// Concatenates `parts` (in order) into the Parquet file `dest` (only the
/// columns `keep` when given), and
/// summarises each cell with `per_cell` as soon as its last row has been
/// read (cells are contiguous in instance order), so at most one cell and two
/// parts are in memory. `on_part` sees every part. Returns the summaries,
/// stacked in cell order.
fn merge_parts(
    parts: &[PathBuf],
    dest: &Path,
    keep: Option<&[&str]>,
    per_cell: &(dyn Fn(&DataFrame) -> PolarsResult<DataFrame> + Sync),
    on_part: &mut dyn FnMut(&DataFrame) -> anyhow::Result<()>,
) -> anyhow::Result<DataFrame> {
    let name = dest.file_name().expect("a file name").to_string_lossy().into_owned();
    let tmp = dest.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    let mut summaries: Vec<DataFrame> = Vec::new();
    // Rows of the cell still open (it may continue in the next part).
    let mut pending: Vec<DataFrame> = Vec::new();
    let mut pending_cell: Option<u32> = None;
    let summarise = |frames: &mut Vec<DataFrame>, out: &mut Vec<DataFrame>| -> anyhow::Result<()> {
        if frames.is_empty() {
            return Ok(());
        }
        let mut rows = frames.remove(0);
        for f in frames.drain(..) {
            rows.vstack_mut(&f)?;
        }
        rows.rechunk_mut();
        out.push(per_cell(&rows)?);
        Ok(())
    };
    if parts.is_empty() {
        bail!("no parts to aggregate");
    }
    // A writer thread encodes the file while this one summarises; a
    // bounded channel keeps at most two parts in memory.
    std::thread::scope(|scope| -> anyhow::Result<()> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<DataFrame>(1);
        let tmp_path = &tmp;
        let writer = scope.spawn(move || -> anyhow::Result<()> {
            let file = std::fs::File::create(tmp_path).with_context(|| format!("creating {}", tmp_path.display()))?;
            let mut file = Some(file);
            let mut writer: Option<polars::io::parquet::write::BatchedWriter<std::fs::File>> = None;
            for part in rx {
                if writer.is_none() {
                    // LZ4: several times cheaper to encode than zstd, for files a
                    // little larger (runs.parquet is the bulk of a big run).
                    let w =
                        ParquetWriter::new(file.take().expect("one file")).with_compression(ParquetCompression::Lz4Raw);
                    writer = Some(w.batched(part.schema())?);
                }
                writer.as_mut().expect("writer").write_batch(&part)?;
            }
            if let Some(w) = writer {
                w.finish()?;
            }
            Ok(())
        });
        let mut result = Ok(());
        for path in parts {
            let step = (|| -> anyhow::Result<()> {
                let part =
                    aggregate::read_parquet(path).with_context(|| format!("reading the part {}", path.display()))?;
                let written = match keep {
                    Some(cols) => part.select(cols.iter().copied())?,
                    None => part.clone(),
                };
                if tx.send(written).is_err() {
                    return Ok(()); // the writer failed: its error is reported below
                }
                on_part(&part)?;
                let cells = part.column("cell")?.u32()?.clone();
                let (Some(first), Some(last)) = (cells.min(), cells.max()) else { return Ok(()) };
                if pending_cell.is_some_and(|c| c != first) {
                    // The open cell ended with the previous part.
                    summarise(&mut pending, &mut summaries)?;
                }
                if first == last {
                    pending.push(part);
                } else {
                    pending.push(part.filter(&cells.lt(last))?);
                    summarise(&mut pending, &mut summaries)?;
                    pending.push(part.filter(&cells.equal(last))?);
                }
                pending_cell = Some(last);
                Ok(())
            })();
            if step.is_err() {
                result = step;
                break;
            }
        }
        drop(tx);
        writer.join().expect("the writer thread does not panic")?;
        result?;
        summarise(&mut pending, &mut summaries)
    })
    .inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })?;
    let f = std::fs::File::open(&tmp)?;
    f.sync_all()?;
    std::fs::rename(&tmp, dest).with_context(|| format!("writing {}", dest.display()))?;
    let mut summary = summaries.remove(0);
    for s in &summaries {
        summary.vstack_mut(s)?;
    }
    summary.rechunk_mut();
    Ok(summary)
}
