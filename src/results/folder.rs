//! A study's output folder as a set of chunks: one Parquet part per chunk of
//! instances and per kind (runs, and for a study with `[evaluate]` its
//! tally and alarms), written as the chunk completes, and `manifest.json`
//! (what ran, with what, which chunks are done, where their parts are and
//! the checksum of each part's bytes). The final files are made from the
//! parts ([`crate::results::finalize`]).
//!
//! A part is a file of its own, `parts/runs-NNNNNN.parquet`, or, in a run
//! that writes every part itself in order (fresh, not a shard), a byte range
//! of the growing `runs.parquet` (or `alarms.parquet`): stored once rather
//! than twice. A resumed run first writes such parts out as files of their
//! own.
//!
//! Nothing read back is trusted as written: every part carries its chunk,
//! kind and instance range in its own Parquet footer ([`PartKind::label`]),
//! and its bytes must match the manifest's checksum ([`PartRef::read`]),
//! so a damaged part, or a manifest entry that points at another part, is
//! caught wherever a part is read (resume computes such a chunk again,
//! `aggregate` refuses it).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::results::detection::ALARMS;
use crate::results::{detection, pages};
use crate::study::Study;
use crate::{checksum, io};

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
    /// Where the study file was read from (absolute, so a folder is
    /// understood from any working directory), and the SHA-256 of the text
    /// that was parsed.
    pub study_path: PathBuf,
    pub study_sha256: String,
    /// Whether the folder's study.toml is this run's copy of the study
    /// (false where the study file itself, or a file of the same text, was
    /// there already: that file is the user's and is never touched).
    #[serde(default)]
    pub study_copy: bool,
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
    /// The checksum of each done chunk's parts as written
    /// ([`checksum::part_checksum`]), by chunk, ascending.
    #[serde(default)]
    pub sums: Vec<PartSums>,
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
    /// Every file published into the folder, by its path there (run.json,
    /// the final files, and what calibrate, plot, report and compare wrote),
    /// with its checksum: what `verify` and every reader check
    /// ([`crate::results::ledger`]). Empty until a run publishes.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub published: BTreeMap<String, Published>,
    /// For a round of a `stop = "when_answered"` run: the looks after the
    /// rounds before it, kept here so that a resumed run's rounds.json has
    /// every look, not only those after the interrupt.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub earlier_looks: Vec<serde_json::Value>,
    /// Set once a finished run of a study that keeps no rows (`[output]
    /// runs = false`) has removed its parts: its done chunks are published
    /// in the tables, not kept as parts.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub parts_removed: bool,
    /// For a round of a `when_answered` run past its first: the instances
    /// at the end of each block of its instance order, one per round
    /// ([`Study::instance_blocks`]). Chunks never straddle two, so a
    /// round's chunks are the next round's first ones. Empty: one block.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub blocks: Vec<u64>,
    /// Set while `aggregate` replays the rounds of a `when_answered` run
    /// (each round published, then answered and looked at), cleared once
    /// its stop is written: a folder left with it set was stopped midway.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub replaying: bool,
}

/// One published file: its checksum ([`checksum::file_checksum`]; a bare
/// SHA-256 in folders written before BLAKE3, under the older field name),
/// the command that wrote it, and whether that command read its inputs
/// unchecked (`--no-verify`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Published {
    #[serde(alias = "sha256")]
    pub checksum: String,
    pub by: String,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub unverified: bool,
}

impl Manifest {
    pub fn new(study: &Study, chunk_size: u64, shard: (u64, u64), backend: &str) -> Manifest {
        let instances = study.instance_count() as u64;
        let blocks = study.instance_blocks();
        let blocks = if blocks.len() > 1 { blocks } else { Vec::new() };
        Manifest {
            format: FORMAT.into(),
            tool_version: env!("CARGO_PKG_VERSION").into(),
            git_commit: GIT_COMMIT.into(),
            study: study.name.clone(),
            study_path: std::path::absolute(&study.path).unwrap_or_else(|_| study.path.clone()),
            study_sha256: study.sha256(),
            study_copy: false,
            weights_sha256: weights_sha256(study),
            seed: study.seed,
            instances,
            chunk_size,
            chunks: chunk_count(&blocks, instances, chunk_size),
            shard,
            backend: backend.into(),
            adapter: None,
            done: Vec::new(),
            sums: Vec::new(),
            inline: Vec::new(),
            inline_file: None,
            alarms_inline_file: None,
            sources: Vec::new(),
            published: BTreeMap::new(),
            earlier_looks: Vec::new(),
            parts_removed: false,
            blocks,
            replaying: false,
        }
    }

    /// The blocks of the instance order, as the ends of their instances.
    fn block_ends(&self) -> Vec<u64> {
        if self.blocks.is_empty() { vec![self.instances] } else { self.blocks.clone() }
    }

    /// Whether the folder's final files are published (the ledger lists run.json).
    pub fn is_published(&self) -> bool {
        self.published.contains_key(RUN_JSON)
    }

    /// Records files a command published (path in the folder, checksum).
    pub fn publish(&mut self, files: impl IntoIterator<Item = (String, String)>, by: &str, unverified: bool) {
        for (name, checksum) in files {
            self.published.insert(name, Published { checksum, by: by.into(), unverified });
        }
    }

    /// Where chunk `c`'s parts are, for the folder `dir` this manifest
    /// describes, with the checksums they must match.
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
            instances: self.range(c),
            shard: self.shard,
            sums: self.sums.iter().find(|s| s.chunk == c).cloned(),
            inline: stored.map(|p| at(&runs_file, &ByteRange { offset: p.offset, length: p.length })),
            tally: stored.and_then(|p| p.tally.as_ref()).map(|r| at(&runs_file, r)),
            alarms: stored.and_then(|p| p.alarms.as_ref()).map(|r| at(&alarms_file, r)),
        }
    }

    /// Records that chunk `sums.chunk` is done, with its parts' checksums.
    pub fn record(&mut self, sums: PartSums) {
        let c = sums.chunk;
        if let Err(at) = self.done.binary_search(&c) {
            self.done.insert(at, c);
        }
        match self.sums.binary_search_by_key(&c, |s| s.chunk) {
            Ok(at) => self.sums[at] = sums,
            Err(at) => self.sums.insert(at, sums),
        }
    }

    /// Forgets chunk `c` (its part failed a check): it is computed again.
    fn forget(&mut self, c: u64) {
        self.done.retain(|&d| d != c);
        self.sums.retain(|s| s.chunk != c);
        self.inline.retain(|p| p.chunk != c);
    }

    /// Checks every done chunk's parts (the kinds the study makes) and keeps
    /// the chunks that pass, each part then a file of its own in parts/
    /// (those stored inside a final file are written out, and that file is
    /// no longer the manifest's); the others are forgotten, to be computed
    /// again. Returns why each forgotten chunk failed.
    pub fn keep_sound_parts(&mut self, dir: &Path, kinds: &[PartKind]) -> anyhow::Result<Vec<String>> {
        let mut failed = Vec::new();
        for c in self.done.clone() {
            let part = self.part(dir, c);
            let checked: anyhow::Result<Vec<(PathBuf, Vec<u8>)>> =
                kinds.iter().map(|&k| Ok((k.path(dir, c), part.read(k)?))).collect();
            match checked {
                Ok(files) if part.inline.is_some() => {
                    for (path, bytes) in files {
                        io::write_atomic_unsynced(&path, &bytes)?;
                    }
                }
                Ok(_) => {}
                Err(e) => {
                    failed.push(format!("{e:#}"));
                    self.forget(c);
                }
            }
        }
        self.inline.clear();
        self.inline_file = None;
        self.alarms_inline_file = None;
        Ok(failed)
    }

    /// The chunks this folder is responsible for.
    pub fn own_chunks(&self) -> impl Iterator<Item = u64> + '_ {
        (0..self.chunks).filter(|c| c % self.shard.1 == self.shard.0 - 1)
    }

    /// The instance indices of chunk `c`: the chunks of each block in turn,
    /// `chunk_size` instances each but the block's last.
    pub fn range(&self, c: u64) -> std::ops::Range<u32> {
        let (mut first, mut begin) = (0, 0);
        for end in self.block_ends() {
            let n = (end - begin).div_ceil(self.chunk_size);
            if c < first + n {
                let start = begin + (c - first) * self.chunk_size;
                return start as u32..(start + self.chunk_size).min(end) as u32;
            }
            (first, begin) = (first + n, end);
        }
        panic!("chunk {c} beyond the run's {}", self.chunks)
    }

    /// Makes this manifest the larger round `round`'s (a manifest made for
    /// it, [`Manifest::new`]) in this one's chunk size, where this one's
    /// blocks are its first ones: the chunks done stay done, and the rest
    /// of the round's chunks follow them. None where they are not.
    pub fn extend_to(&mut self, round: &Manifest) -> Option<()> {
        let (mine, theirs) = (self.block_ends(), round.block_ends());
        if theirs.len() <= mine.len() || theirs[..mine.len()] != mine[..] {
            return None;
        }
        self.blocks = theirs;
        self.instances = round.instances;
        self.chunks = chunk_count(&self.blocks, self.instances, self.chunk_size);
        Some(())
    }

    pub fn load(dir: &Path) -> anyhow::Result<Manifest> {
        let path = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path).map_err(|e| io::explain(e, "reading", &path))?;
        let m: Manifest =
            serde_json::from_str(&text).with_context(|| format!("{}: not a scara-mc manifest", path.display()))?;
        if m.format != FORMAT {
            bail!("{}: format `{}`, expected `{FORMAT}`", path.display(), m.format);
        }
        if m.chunk_size == 0
            || m.shard.1 == 0
            || m.shard.0 == 0
            || m.shard.0 > m.shard.1
            || m.done.iter().chain(m.sums.iter().map(|s| &s.chunk)).any(|&c| c >= m.chunks)
            || m.blocks.first() == Some(&0)
            || m.blocks.windows(2).any(|w| w[0] >= w[1])
            || m.blocks.last().is_some_and(|&e| e != m.instances)
            || m.chunks != chunk_count(&m.blocks, m.instances, m.chunk_size)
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
        io::write_atomic(&dir.join(MANIFEST), text.as_bytes())
    }

    /// Why `other` (this invocation) cannot continue or join the run this
    /// manifest describes (the folder's): every field that differs, named;
    /// None when they agree.
    pub fn mismatch(&self, other: &Manifest) -> Option<String> {
        let mut diffs = Vec::new();
        let mut check = |what: &str, a: String, b: String| {
            if a != b {
                diffs.push(format!("{what}: {a} in the folder, {b} in this run"));
            }
        };
        check("study file (SHA-256)", self.study_sha256.clone(), other.study_sha256.clone());
        check("weights (SHA-256)", self.weights_sha256.clone(), other.weights_sha256.clone());
        check("seed", self.seed.to_string(), other.seed.to_string());
        check("tool version", self.tool_version.clone(), other.tool_version.clone());
        check("git commit", self.git_commit.clone(), other.git_commit.clone());
        check("instances", self.instances.to_string(), other.instances.to_string());
        check("chunk size", self.chunk_size.to_string(), other.chunk_size.to_string());
        check("rounds (instance blocks)", format!("{:?}", self.block_ends()), format!("{:?}", other.block_ends()));
        check("backend", self.backend.clone(), other.backend.clone());
        // Two GPU models may round sin/cos differently: their parts would not mix.
        let adapter = |m: &Manifest| {
            m.adapter.as_ref().map_or("none".to_string(), |a| format!("{} [{}]", a["name"], a["driver"]))
        };
        check("GPU adapter", adapter(self), adapter(other));
        (!diffs.is_empty()).then(|| diffs.join("; "))
    }
}

/// How many chunks of `chunk_size` the blocks ending at `blocks` (empty:
/// one block of `instances`) make, none straddling two.
pub fn chunk_count(blocks: &[u64], instances: u64, chunk_size: u64) -> u64 {
    let size = chunk_size.max(1);
    if blocks.is_empty() {
        return instances.div_ceil(size);
    }
    let mut begin = 0;
    blocks.iter().map(|&end| (end - std::mem::replace(&mut begin, end)).div_ceil(size)).sum()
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
    checksum::hex(&h.finalize())
}

/// The kinds of part a chunk has: its runs (always), its tally (the
/// detection table's counts, for a study with `[evaluate]`) and its alarms
/// (when the study keeps them).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PartKind {
    Runs,
    Tally,
    Alarms,
    /// The rows a study keeps of each cell's first replicates (`[output]
    /// runs = { sample = N }`); always a file of its own.
    Sample,
}

impl PartKind {
    /// The kinds a chunk of `study` has.
    pub fn of(study: &Study) -> Vec<PartKind> {
        let evaluates = study.context.evaluate.is_some();
        let mut kinds = vec![PartKind::Runs];
        if evaluates {
            kinds.push(PartKind::Tally);
        }
        if evaluates && study.write_alarms {
            kinds.push(PartKind::Alarms);
        }
        if study.sample_runs().is_some() {
            kinds.push(PartKind::Sample);
        }
        kinds
    }

    pub fn name(self) -> &'static str {
        match self {
            PartKind::Runs => "runs",
            PartKind::Tally => "tally",
            PartKind::Alarms => "alarms",
            PartKind::Sample => "sample",
        }
    }

    /// Where the part of chunk `c` is as a file of its own.
    pub fn path(self, dir: &Path, c: u64) -> PathBuf {
        dir.join("parts").join(format!("{}-{c:06}.parquet", self.name()))
    }

    /// What a part says about itself in its footer ([`pages::PART_KEY`]).
    pub fn label(self, chunk: u64, instances: &std::ops::Range<u32>) -> String {
        format!(r#"{{"kind":"{}","chunk":{chunk},"instances":[{},{}]}}"#, self.name(), instances.start, instances.end)
    }
}

pub fn part_path(dir: &Path, chunk: u64) -> PathBuf {
    PartKind::Runs.path(dir, chunk)
}

/// A chunk's tally part (the detection table's counts) as a file of its own.
pub fn tally_part_path(dir: &Path, chunk: u64) -> PathBuf {
    PartKind::Tally.path(dir, chunk)
}

/// One chunk's parts encoded: the bytes of each kind it has, labelled.
pub struct EncodedChunk {
    pub chunk: u64,
    pub parts: Vec<(PartKind, Vec<u8>)>,
}

impl EncodedChunk {
    /// Encodes chunk `chunk`'s frames (instances `range`), each labelled.
    pub fn encode(
        chunk: u64,
        range: &std::ops::Range<u32>,
        frames: Vec<(PartKind, &mut polars::prelude::DataFrame)>,
    ) -> anyhow::Result<EncodedChunk> {
        let parts = frames
            .into_iter()
            .map(|(kind, df)| {
                let label = kind.label(chunk, range);
                Ok((kind, pages::part_bytes(df, &crate::results::table::min_max_pays, Some(&label))?))
            })
            .collect::<anyhow::Result<_>>()?;
        Ok(EncodedChunk { chunk, parts })
    }

    /// The checksum of each part, for the manifest.
    pub fn sums(&self) -> PartSums {
        let of = |k: PartKind| self.parts.iter().find(|p| p.0 == k).map(|p| checksum::part_checksum(&p.1));
        PartSums {
            chunk: self.chunk,
            runs: of(PartKind::Runs).unwrap_or_default(),
            tally: of(PartKind::Tally),
            alarms: of(PartKind::Alarms),
            sample: of(PartKind::Sample),
        }
    }

    /// Writes each part as a file of its own in `dir`/parts (not synced).
    pub fn write_files(&self, dir: &Path) -> anyhow::Result<()> {
        for (kind, bytes) in &self.parts {
            io::write_atomic_unsynced(&kind.path(dir, self.chunk), bytes)?;
        }
        Ok(())
    }

    /// The part of `kind` (moved out).
    pub fn take(&mut self, kind: PartKind) -> Option<Vec<u8>> {
        let at = self.parts.iter().position(|p| p.0 == kind)?;
        Some(self.parts.remove(at).1)
    }
}

/// The checksums of a chunk's parts as they were written ([`checksum::part_checksum`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PartSums {
    pub chunk: u64,
    pub runs: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tally: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alarms: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample: Option<String>,
}

impl PartSums {
    fn of(&self, kind: PartKind) -> Option<&str> {
        match kind {
            PartKind::Runs => Some(&self.runs),
            PartKind::Tally => self.tally.as_deref(),
            PartKind::Alarms => self.alarms.as_deref(),
            PartKind::Sample => self.sample.as_deref(),
        }
    }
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

impl InlinePart {
    /// A runs part at `range` of the file, without a tally or alarm part.
    pub fn at(chunk: u64, range: std::ops::Range<u64>) -> InlinePart {
        InlinePart { chunk, offset: range.start, length: range.end - range.start, tally: None, alarms: None }
    }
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

/// Where one chunk's parts are (files in `dir`/parts, or byte ranges of
/// files there: `inline`, the runs part; `tally`, `alarms`) and what they
/// must hash to.
#[derive(Clone, Debug)]
pub struct PartRef {
    pub dir: PathBuf,
    pub chunk: u64,
    pub instances: std::ops::Range<u32>,
    pub shard: (u64, u64),
    pub sums: Option<PartSums>,
    pub inline: Option<(PathBuf, std::ops::Range<u64>)>,
    pub tally: Option<(PathBuf, std::ops::Range<u64>)>,
    pub alarms: Option<(PathBuf, std::ops::Range<u64>)>,
}

impl PartRef {
    /// Where the part of `kind` is: a file, and a byte range of it if inline.
    fn location(&self, kind: PartKind) -> (PathBuf, Option<std::ops::Range<u64>>) {
        let stored = match kind {
            PartKind::Runs => &self.inline,
            PartKind::Tally => &self.tally,
            PartKind::Alarms => &self.alarms,
            PartKind::Sample => &None,
        };
        match stored {
            Some((file, range)) => (file.clone(), Some(range.clone())),
            None => (kind.path(&self.dir, self.chunk), None),
        }
    }

    /// Whether the file the runs part is in exists.
    pub fn exists(&self) -> bool {
        self.location(PartKind::Runs).0.exists()
    }

    /// The part of `kind`'s bytes (a whole Parquet file), checked: they
    /// must match the manifest's checksum and be labelled with this chunk,
    /// kind and instance range. The error names the part, where it is, and
    /// what failed.
    pub fn read(&self, kind: PartKind) -> anyhow::Result<Vec<u8>> {
        let (path, range) = self.location(kind);
        let shard =
            if self.shard.1 > 1 { format!(" of shard {}/{}", self.shard.0, self.shard.1) } else { String::new() };
        let at = range.as_ref().map_or(String::new(), |r| format!(", bytes {}..{}", r.start, r.end));
        let what = format!(
            "the {} part of chunk {} (instances {}..{}){shard} in {}{at}",
            kind.name(),
            self.chunk,
            self.instances.start,
            self.instances.end,
            path.display()
        );
        let bytes = read_range(&path, range).with_context(|| what.clone())?;
        let Some(expected) = self.sums.as_ref().and_then(|s| s.of(kind)) else {
            bail!("{what}: the manifest records no checksum for it");
        };
        if !checksum::part_checksum_matches(&bytes, expected) {
            bail!("{what}: its bytes do not match the checksum the manifest recorded when it was written (damaged)");
        }
        let label = kind.label(self.chunk, &self.instances);
        match pages::part_label(&bytes) {
            Some(l) if l == label => Ok(bytes),
            found => bail!(
                "{what}: it is labelled {}, not {label}: the manifest points at another part",
                found.unwrap_or_else(|| "nothing".into())
            ),
        }
    }
}

/// The bytes of `path`, or of its byte range `range`.
fn read_range(path: &Path, range: Option<std::ops::Range<u64>>) -> anyhow::Result<Vec<u8>> {
    use std::io::{Read, Seek};
    let Some(range) = range else { return std::fs::read(path).map_err(|e| io::explain(e, "reading", path)) };
    let mut file = std::fs::File::open(path).map_err(|e| io::explain(e, "reading", path))?;
    file.seek(std::io::SeekFrom::Start(range.start))?;
    let mut bytes = Vec::new();
    file.take(range.end - range.start).read_to_end(&mut bytes)?;
    if bytes.len() as u64 != range.end - range.start {
        bail!("the file ends inside the part");
    }
    Ok(bytes)
}

/// The names scara-mc writes into an output folder, besides parts/ and
/// the lock: a file of one of these names is the tool's where the folder's
/// manifest is (study.toml only where the manifest says it wrote the copy).
pub const OWN_FILES: [&str; 19] = [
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
    "compare.csv",
    "figures",
    ANSWERS,
    WARNINGS,
    TUNE_CSV,
    ROUNDS,
];

/// A `when_answered` run's record of its rounds (runner::rounds).
pub const ROUNDS: &str = "rounds.json";

/// Every warning of a run in full (the terminal gets one line per kind).
pub const WARNINGS: &str = "warnings.txt";

/// The file `tune` writes into its folder.
pub const TUNE_CSV: &str = "tune.csv";

/// The folder the answers go to, in the output folder.
pub const ANSWERS: &str = "answers";

/// A temporary file of an atomic write ([`crate::io::write_atomic`], finalize).
pub fn is_temp(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp")
}

/// Whether `name` (in parts/) is a part file: `runs-000012.parquet`.
pub fn is_part_name(name: &str) -> bool {
    let Some(stem) = name.strip_suffix(".parquet") else { return false };
    let Some((kind, chunk)) = stem.split_once('-') else { return false };
    let kinds = [PartKind::Runs, PartKind::Tally, PartKind::Alarms, PartKind::Sample].map(PartKind::name);
    kinds.contains(&kind) && chunk.len() >= 6 && chunk.bytes().all(|b| b.is_ascii_digit())
}

/// Removes the temporary files in `dir` (what a killed run was writing).
pub fn remove_temps(dir: &Path) -> anyhow::Result<()> {
    for e in std::fs::read_dir(dir).map_err(|e| io::explain(e, "reading", dir))? {
        let name = e?.file_name().to_string_lossy().into_owned();
        if is_temp(&name) {
            let p = dir.join(&name);
            std::fs::remove_file(&p).map_err(|e| io::explain(e, "removing", &p))?;
        }
    }
    Ok(())
}

/// The file that lists a finished folder's final files with their
/// checksums (under `files`); published last. The manifest's ledger holds
/// its own checksum, so it does not vouch for itself.
pub const RUN_JSON: &str = "run.json";
