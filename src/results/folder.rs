//! A study's output folder as a set of chunks: one Parquet part per chunk of
//! instances, written as it completes, `manifest.json` (what ran, with what,
//! which chunks are done and where their parts are) and, once every chunk is
//! there, the final `runs.parquet` and summaries, built by streaming the
//! parts in order so memory stays bounded whatever the study's size.
//!
//! A part is a file of its own, `parts/runs-NNNNNN.parquet`, or, in a run
//! that writes every part itself in order (fresh, not a shard), a byte range
//! of the growing `runs.parquet`: [`pages::FileConcat`] appends parts whole,
//! so each stays a valid Parquet file inside it, stored once rather than
//! twice. A resumed run first writes such parts out as files of their own.
//!
//! Every file appears by rename (temporary file, rename): an interruption
//! leaves whole parts and a manifest that lists only parts that were
//! written. The final files depend only on the parts, so a resumed run, or
//! shards merged by `aggregate`, give the same bytes as one uninterrupted run.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use indicatif::ProgressBar;
use polars::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::results::detection::ALARMS;
use crate::results::summary::SummaryTable;
use crate::results::tally::{DetectionTable, Tally};
use crate::results::{aggregate, detection, pages, table};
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
    /// The done chunks whose runs part lies inside `inline_file` rather
    /// than in parts/, ascending.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub inline: Vec<InlinePart>,
    /// The file in this folder that holds them: runs.parquet's temporary
    /// name while it grows, runs.parquet once complete.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inline_file: Option<String>,
    /// The file that holds the inline alarm parts: alarms.parquet's
    /// temporary name while it grows, alarms.parquet once complete.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alarms_inline_file: Option<String>,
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
            inline: Vec::new(),
            inline_file: None,
            alarms_inline_file: None,
            sources: Vec::new(),
        }
    }

    /// Where chunk `c`'s parts are, for the folder `dir` this manifest describes.
    pub fn part(&self, dir: &Path, c: u64) -> PartRef {
        // Renamed to its final name, the manifest not yet saved again (a run
        // killed in between): the bytes are the same.
        let file = |named: &Option<String>, last: &str| {
            named.as_deref().map(|f| dir.join(f)).filter(|f| f.exists()).unwrap_or_else(|| dir.join(last))
        };
        let (runs_file, alarms_file) =
            (file(&self.inline_file, "runs.parquet"), file(&self.alarms_inline_file, ALARMS));
        let at = |f: &PathBuf, r: &ByteRange| (f.clone(), r.offset..r.offset + r.length);
        let stored = self.inline.iter().find(|p| p.chunk == c);
        PartRef {
            dir: dir.to_path_buf(),
            chunk: c,
            inline: stored.map(|p| at(&runs_file, &ByteRange { offset: p.offset, length: p.length })),
            tally: stored.and_then(|p| p.tally.as_ref()).map(|r| at(&runs_file, r)),
            alarms: stored.and_then(|p| p.alarms.as_ref()).map(|r| at(&alarms_file, r)),
        }
    }

    /// Writes every part stored inside a final file out to parts/ (those
    /// whose bytes are whole: a crash may have cut the file short), so that
    /// the folder's parts are all files of their own; the chunks of the
    /// others are left to be computed again.
    pub fn write_out_inline_parts(&mut self, dir: &Path) -> anyhow::Result<()> {
        let stored: Vec<PartRef> = self.inline.iter().map(|p| self.part(dir, p.chunk)).collect();
        for part in stored {
            match self.whole_inline_parts(dir, &part) {
                Some(files) => {
                    for (path, bytes) in files {
                        crate::io::write_atomic_unsynced(&path, &bytes)?;
                    }
                }
                None => self.done.retain(|&d| d != part.chunk),
            }
        }
        self.inline.clear();
        self.inline_file = None;
        self.alarms_inline_file = None;
        Ok(())
    }

    /// A chunk's parts stored inside the final files, each with the file
    /// it is written out to; None if one of them is cut short or damaged.
    fn whole_inline_parts(&self, dir: &Path, part: &PartRef) -> Option<Vec<(PathBuf, Vec<u8>)>> {
        let c = part.chunk;
        let rows = |b: &Vec<u8>| footer_rows(&mut Cursor::new(b));
        let runs = part.read().ok().filter(|b| rows(b) == Some(self.range(c).len()))?;
        let mut files = vec![(part_path(dir, c), runs)];
        if part.tally.is_some() {
            files.push((tally_part_path(dir, c), part.read_tally().ok().filter(|b| rows(b).is_some())?));
        }
        if part.alarms.is_some() {
            files.push((detection::alarms_part_path(dir, c), part.read_alarms().ok().filter(|b| rows(b).is_some())?));
        }
        Some(files)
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

/// A chunk's tally part (the detection table's counts) as a file of its own.
pub fn tally_part_path(dir: &Path, chunk: u64) -> PathBuf {
    dir.join("parts").join(format!("tally-{chunk:06}.parquet"))
}

/// A chunk's parts stored inside the final files ([`Manifest::inline`]):
/// the runs part as a byte range of the runs file, its tally part (when the
/// study evaluates settings) right after it there, a range no footer lists,
/// and its alarm part (when alarms are kept) as a range of the alarms file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InlinePart {
    pub chunk: u64,
    pub offset: u64,
    pub length: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tally: Option<ByteRange>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alarms: Option<ByteRange>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ByteRange {
    pub offset: u64,
    pub length: u64,
}

impl From<std::ops::Range<u64>> for ByteRange {
    fn from(r: std::ops::Range<u64>) -> ByteRange {
        ByteRange { offset: r.start, length: r.end - r.start }
    }
}

/// Where one chunk's parts are: files in `dir`/parts, or byte ranges of
/// files there (`inline`: the runs part; `tally`, `alarms`).
#[derive(Clone, Debug)]
pub struct PartRef {
    pub dir: PathBuf,
    pub chunk: u64,
    pub inline: Option<(PathBuf, std::ops::Range<u64>)>,
    pub tally: Option<(PathBuf, std::ops::Range<u64>)>,
    pub alarms: Option<(PathBuf, std::ops::Range<u64>)>,
}

impl PartRef {
    /// The file the runs part is in.
    pub fn path(&self) -> PathBuf {
        match &self.inline {
            Some((file, _)) => file.clone(),
            None => part_path(&self.dir, self.chunk),
        }
    }

    pub fn exists(&self) -> bool {
        self.path().exists()
    }

    /// The runs part's bytes (a whole Parquet file).
    pub fn read(&self) -> anyhow::Result<Vec<u8>> {
        read_part(self.inline.as_ref(), &part_path(&self.dir, self.chunk), "part", self.chunk)
    }

    /// The tally part's bytes.
    pub fn read_tally(&self) -> anyhow::Result<Vec<u8>> {
        read_part(self.tally.as_ref(), &tally_part_path(&self.dir, self.chunk), "tally part", self.chunk)
    }

    /// The alarm part's bytes.
    pub fn read_alarms(&self) -> anyhow::Result<Vec<u8>> {
        read_part(self.alarms.as_ref(), &detection::alarms_part_path(&self.dir, self.chunk), "alarm part", self.chunk)
    }
}

/// A part's bytes: the byte range `inline` of its file, or the file `own`.
fn read_part(
    inline: Option<&(PathBuf, std::ops::Range<u64>)>,
    own: &Path,
    kind: &str,
    chunk: u64,
) -> anyhow::Result<Vec<u8>> {
    use std::io::{Read, Seek};
    let path = inline.map_or(own, |(f, _)| f.as_path());
    let what = || format!("reading the {kind} of chunk {chunk} in {}", path.display());
    let Some((_, range)) = inline else { return std::fs::read(path).with_context(what) };
    let mut file = std::fs::File::open(path).with_context(what)?;
    file.seek(std::io::SeekFrom::Start(range.start)).with_context(what)?;
    let mut bytes = Vec::new();
    file.take(range.end - range.start).read_to_end(&mut bytes).with_context(what)?;
    if bytes.len() as u64 != range.end - range.start {
        bail!("{}: the file ends inside the part", what());
    }
    Ok(bytes)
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

/// The row count in a part's Parquet footer; None when the file is
/// missing or its footer cannot be read (a part a crash cut short).
pub fn part_rows(path: &Path) -> Option<usize> {
    footer_rows(&mut std::fs::File::open(path).ok()?)
}

/// The row count in the footer of the Parquet file `file` reads; None when it cannot be read.
fn footer_rows(file: &mut (impl std::io::Read + std::io::Seek)) -> Option<usize> {
    polars_parquet::parquet::read::read_metadata(file).ok().map(|m| m.num_rows)
}

/// A temporary file of an atomic write ([`crate::io::write_atomic`], finalize).
pub fn is_temp(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp")
}

/// Removes what an earlier run wrote (its parts and temporary files
/// included); other files stay.
pub fn clear(dir: &Path) -> anyhow::Result<()> {
    remove_temps(dir)?;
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

/// Removes the temporary files in `dir` (what a killed run was writing).
pub fn remove_temps(dir: &Path) -> anyhow::Result<()> {
    for e in std::fs::read_dir(dir)? {
        let name = e?.file_name().to_string_lossy().into_owned();
        if is_temp(&name) {
            std::fs::remove_file(dir.join(&name)).with_context(|| format!("removing {name}"))?;
        }
    }
    Ok(())
}

/// A final Parquet file built part by part in a temporary file beside
/// `dest`, renamed into place only when complete: the parts appended whole
/// ([`pages::FileConcat`]).
pub struct GrowingFile {
    tmp: PathBuf,
    dest: PathBuf,
    /// The file again, to start its write-back as it grows.
    handle: std::fs::File,
    /// The file's length after each of the last three appends, oldest
    /// first (see `write_behind`).
    ends: [u64; 3],
    /// None once finished.
    concat: Option<pages::FileConcat<std::fs::File>>,
    /// Left in place when unfinished (it holds parts a resume reads back).
    keep_unfinished: bool,
}

impl GrowingFile {
    pub fn create(dest: &Path) -> anyhow::Result<GrowingFile> {
        let tmp = crate::io::temp_beside(dest);
        let file = std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let handle = file.try_clone()?;
        // A part is one write: nothing waits in a buffer once `append` returns.
        let concat = Some(pages::FileConcat::new(file));
        let dest = dest.to_path_buf();
        Ok(GrowingFile { tmp, dest, handle, concat, ends: [0; 3], keep_unfinished: false })
    }

    /// The temporary file's name (in `dest`'s folder).
    pub fn temp_name(&self) -> String {
        self.tmp.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
    }

    /// Appends a part (a whole Parquet file's bytes), its row groups listed
    /// in the final footer with `listed`, or only kept as bytes; returns
    /// where it lies in the file.
    pub fn append(&mut self, part: polars_buffer::Buffer<u8>, listed: bool) -> anyhow::Result<std::ops::Range<u64>> {
        let concat = self.concat.as_mut().expect("not finished");
        let range = if listed { concat.append(&part)? } else { concat.append_unlisted(&part)? };
        #[cfg(target_os = "linux")]
        self.write_behind()?;
        Ok(range)
    }

    /// Starts writing what was appended to disk, without waiting for it (so
    /// the sync in `finish` has little left to do), and lets out of the page
    /// cache what the two appends before it left, which have had a chunk's
    /// time or two to reach the disk (pages still dirty stay; they get a
    /// second try at the next append, and nothing here waits for the disk).
    /// Nothing rereads those bytes during the run, and writing into pages
    /// just released costs a fraction of writing into fresh ones: on this
    /// project's 2-core virtual machine a fresh process wrote 340 MB in
    /// 0.9–1.2 s when the file's pages stayed cached, and in 0.17–0.30 s
    /// when they were released behind the writer. A long run also no longer
    /// fills the page cache with its output.
    #[cfg(target_os = "linux")]
    fn write_behind(&mut self) -> anyhow::Result<()> {
        use std::io::Seek;
        use std::os::fd::AsRawFd;
        let fd = self.handle.as_raw_fd();
        // The shared file offset: where the parts written so far end.
        let end = self.handle.stream_position()?;
        let [from, _, to] = self.ends.map(|e| e as i64);
        // SAFETY: a valid open descriptor and byte ranges within the file;
        // both calls only schedule write-back or drop clean cached pages.
        unsafe {
            libc::sync_file_range(fd, to, end as i64 - to, libc::SYNC_FILE_RANGE_WRITE);
            if to > from {
                libc::posix_fadvise(fd, from, to - from, libc::POSIX_FADV_DONTNEED);
            }
        }
        self.ends = [self.ends[1], self.ends[2], end];
        Ok(())
    }

    /// Writes the footer, syncs the file and renames it into place.
    pub fn finish(mut self) -> anyhow::Result<()> {
        let file = self.concat.take().expect("not finished").finish()?;
        let Some(file) = file else { bail!("no parts for {}", self.dest.display()) };
        file.sync_all()?;
        std::fs::rename(&self.tmp, &self.dest).with_context(|| format!("writing {}", self.dest.display()))?;
        Ok(())
    }
}

impl Drop for GrowingFile {
    /// An unfinished file (a failed or interrupted run) is removed, unless
    /// it holds parts.
    fn drop(&mut self) {
        if self.concat.is_some() && !self.keep_unfinished {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// One chunk's parts as a run makes them: each as its frame (or tally) and
/// its file's bytes.
pub struct ChunkParts<'f> {
    pub chunk: u64,
    pub runs: (&'f DataFrame, polars_buffer::Buffer<u8>),
    pub tally: Option<(Tally, polars_buffer::Buffer<u8>)>,
    pub alarms: Option<polars_buffer::Buffer<u8>>,
}

/// What [`finalize`] needs besides the parts, gathered as the parts are
/// made by a run that writes every part itself, in order: each cell's
/// summary, the detection table's counts, the count of diverged runs, and
/// `runs.parquet` (and `alarms.parquet`) growing part by part, the parts
/// stored in them and nowhere else (the tally parts in runs.parquet, as
/// bytes its footer does not list). The final files then need no second
/// reading of the parts.
pub struct Summaries<'a> {
    runs: SummaryTable<'a>,
    detection: Option<DetectionTable<'a>>,
    diverged: usize,
    /// runs.parquet and alarms.parquet as they grow (None: finalize copies the parts).
    files: Option<(GrowingFile, Option<GrowingFile>)>,
}

impl<'a> Summaries<'a> {
    /// Summaries only; with `out`, the final files in `out` grow too.
    pub fn new(study: &'a Study, out: Option<&Path>) -> anyhow::Result<Summaries<'a>> {
        let evaluates = study.context.evaluate.is_some();
        let files = match out {
            Some(dir) => {
                let mut runs = GrowingFile::create(&dir.join("runs.parquet"))?;
                runs.keep_unfinished = true;
                let alarms = match evaluates && study.write_alarms {
                    true => {
                        let mut a = GrowingFile::create(&dir.join(ALARMS))?;
                        a.keep_unfinished = true;
                        Some(a)
                    }
                    false => None,
                };
                Some((runs, alarms))
            }
            None => None,
        };
        Ok(Summaries {
            runs: SummaryTable::new(study),
            detection: evaluates.then(|| DetectionTable::new(study)),
            diverged: 0,
            files,
        })
    }

    /// Takes the next chunk's parts; returns where they now lie in the
    /// growing files (None without files).
    pub fn push(&mut self, parts: ChunkParts) -> anyhow::Result<Option<InlinePart>> {
        let (runs, runs_bytes) = parts.runs;
        self.push_runs(runs)?;
        let mut stored = None;
        if let Some((runs_file, alarms_file)) = self.files.as_mut() {
            let range = runs_file.append(runs_bytes, true)?;
            let mut p = InlinePart {
                chunk: parts.chunk,
                offset: range.start,
                length: range.end - range.start,
                tally: None,
                alarms: None,
            };
            if let Some((_, bytes)) = &parts.tally {
                p.tally = Some(runs_file.append(bytes.clone(), false)?.into());
            }
            if let (Some(file), Some(bytes)) = (alarms_file.as_mut(), parts.alarms) {
                p.alarms = Some(file.append(bytes, true)?.into());
            }
            stored = Some(p);
        }
        if let Some((tally, _)) = parts.tally {
            self.push_tally(tally)?;
        }
        Ok(stored)
    }

    /// The growing files' (temporary) names: runs, alarms (None without files).
    pub fn file_names(&self) -> Option<(String, Option<String>)> {
        self.files.as_ref().map(|(runs, alarms)| (runs.temp_name(), alarms.as_ref().map(|a| a.temp_name())))
    }

    fn push_runs(&mut self, runs: &DataFrame) -> anyhow::Result<()> {
        self.diverged += runs.column("diverged")?.bool()?.sum().unwrap_or(0) as usize;
        self.runs.push(runs)
    }

    fn push_tally(&mut self, tally: Tally) -> anyhow::Result<()> {
        match self.detection.as_mut() {
            Some(d) => d.push(tally),
            None => Ok(()),
        }
    }
}

/// Writes the final files into `out` from the parts, in chunk order:
/// `runs.parquet` (one row group per part), `summary.parquet` and
/// `summary.csv`, and, when the study evaluates settings in one pass,
/// `detection.parquet` and `detection.csv` from the tally parts and
/// `alarms.parquet` from the alarm parts (when it keeps them). With `known`
/// (gathered while the parts were made, with the files grown in `out`) the
/// files only get their footers; otherwise the parts are read back,
/// summarised and copied. Returns the summary and the number of diverged runs.
pub fn finalize(
    study: &Study,
    parts: &[PartRef],
    out: &Path,
    bar: &ProgressBar,
    known: Option<Summaries>,
) -> anyhow::Result<(DataFrame, usize)> {
    let evaluates = study.context.evaluate.is_some();
    let summaries = match known {
        Some(mut s) => {
            let (runs, alarms) = s.files.take().context("summaries gathered without their files")?;
            runs.finish()?;
            if let Some(a) = alarms {
                a.finish()?;
            }
            s
        }
        None => {
            let mut s = Summaries::new(study, None)?;
            // runs.parquet as a run that writes every part grows it: each
            // chunk's runs part, then its tally part (unlisted).
            let runs = |p: &PartRef| -> anyhow::Result<(Vec<u8>, Option<Vec<u8>>)> {
                Ok((p.read()?, if evaluates { Some(p.read_tally()?) } else { None }))
            };
            let read = &mut |p: &DataFrame, tally: Option<&[u8]>| -> anyhow::Result<()> {
                s.push_runs(p)?;
                if let Some(bytes) = tally {
                    let frame = ParquetReader::new(Cursor::new(bytes)).finish()?;
                    s.push_tally(Tally::from_frame(study, &frame)?)?;
                }
                Ok(())
            };
            copy_parts(parts, &runs, &out.join("runs.parquet"), read, bar)?;
            if evaluates && study.write_alarms {
                let alarms = |p: &PartRef| Ok((p.read_alarms()?, None));
                copy_parts(parts, &alarms, &out.join(ALARMS), &mut |_, _| Ok(()), &ProgressBar::hidden())?;
            }
            s
        }
    };
    let diverged = summaries.diverged;
    let mut summary = summaries.runs.finish()?;
    aggregate::add_excess_detection(&mut summary, study, &[])?;
    table::write_parquet(&mut summary, &out.join("summary.parquet"))?;
    table::write_csv(&mut summary, &out.join("summary.csv"))?;
    if let Some(table) = summaries.detection {
        let mut detection = table.finish()?;
        aggregate::add_excess_detection(&mut detection, study, &detection::SETTING_KEYS)?;
        table::write_parquet(&mut detection, &out.join(detection::DETECTION))?;
        table::write_csv(&mut detection, &out.join(detection::DETECTION_CSV))?;
    }
    Ok((summary, diverged))
}

/// The bytes of a part to copy, and of one to keep after it unlisted.
type PartBytes = (Vec<u8>, Option<Vec<u8>>);

/// Takes each copied part, decoded, with the bytes kept after it.
type ReadPart<'r> = dyn FnMut(&DataFrame, Option<&[u8]>) -> anyhow::Result<()> + 'r;

/// Concatenates the files `bytes` gives for `parts` (in order) into the
/// Parquet file `dest` on a thread of its own (each second file unlisted
/// after its part), while this one decodes each part for `read` (with the
/// second file's bytes). A bounded channel keeps at most two parts in memory.
fn copy_parts(
    parts: &[PartRef],
    bytes: &(dyn Fn(&PartRef) -> anyhow::Result<PartBytes> + Sync),
    dest: &Path,
    read: &mut ReadPart,
    bar: &ProgressBar,
) -> anyhow::Result<()> {
    use polars_buffer::Buffer;
    if parts.is_empty() {
        bail!("no parts to aggregate");
    }
    let file = GrowingFile::create(dest)?;
    std::thread::scope(|scope| -> anyhow::Result<()> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<(Buffer<u8>, Option<Buffer<u8>>)>(1);
        let writer = scope.spawn(move || -> anyhow::Result<()> {
            let mut file = file;
            for (bytes, unlisted) in rx {
                file.append(bytes, true)?;
                if let Some(b) = unlisted {
                    file.append(b, false)?;
                }
            }
            file.finish()
        });
        let mut result = Ok(());
        for p in parts {
            let step = (|| -> anyhow::Result<()> {
                let (listed, unlisted) = bytes(p)?;
                let (listed, unlisted) = (Buffer::from(listed), unlisted.map(Buffer::from));
                let part = ParquetReader::new(Cursor::new(listed.as_slice()))
                    .finish()
                    .map_err(anyhow::Error::from)
                    .with_context(|| format!("reading the part of chunk {} in {}", p.chunk, p.dir.display()))?;
                if tx.send((listed, unlisted.clone())).is_err() {
                    return Ok(()); // the writer failed: its error is reported below
                }
                read(&part, unlisted.as_ref().map(|b| b.as_slice()))
                    .with_context(|| format!("reading the tally part of chunk {} in {}", p.chunk, p.dir.display()))?;
                bar.inc(1);
                Ok(())
            })();
            if step.is_err() {
                result = step;
                break;
            }
        }
        drop(tx);
        let written = writer.join().expect("the writer thread does not panic");
        result.and(written)
    })
}
