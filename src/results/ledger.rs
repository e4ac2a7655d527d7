//! What an output folder vouches for, and what in it is scara-mc's.
//!
//! The manifest's ledger ([`Manifest::published`]) lists every file a
//! command published into the folder (run.json and the final files,
//! calibration.csv, the figures, the report, compare.csv) with its checksum
//! ([`checksum::file_checksum`]) and the command that wrote it. run.json is
//! one of them: nothing in the folder vouches for itself. Here:
//!
//! - [`Contents`]: which files a run may replace or remove, only its own,
//!   known by name and by the manifest; the user's study file never.
//! - [`verify_folder`]: the folder end to end (parts, ledger, run.json).
//! - [`Inputs`]: what `report`, `plot`, `calibrate` and `compare` read,
//!   checked against the ledger before it is read, and [`Inputs::record`],
//!   their own files into the ledger.
//! - [`guarded`]: a reader that panics on a damaged file (read with
//!   `--no-verify`) ends in an error naming the folder instead.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};

use crate::checksum::{self, FileHash};
use crate::io::{self, FolderLock};
use crate::results::folder::{MANIFEST, Manifest, OWN_FILES, PartKind, Published, RUN_JSON, is_part_name, is_temp};
use crate::study::Study;

/// What the folder's study.toml is to a run of `study`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StudyFile {
    /// There is none: the run writes its copy.
    Absent,
    /// The study file itself (the same file, or the same text): the user's,
    /// never written or removed; it stands for the copy.
    TheStudy,
    /// A copy an earlier run wrote (its manifest says so): replaced.
    OwnCopy,
    /// Someone else's file: a run cannot put its copy there.
    Foreign,
}

/// An output folder's entries sorted into scara-mc's own and the rest.
pub struct Contents {
    /// The folder's manifest, where it has one.
    pub manifest: Option<Manifest>,
    /// Files and folders scara-mc wrote (the lock aside): what `--force`
    /// removes. Folders last, each after the files in it.
    pub own: Vec<PathBuf>,
    /// What is not scara-mc's, by its path in the folder: never touched.
    pub foreign: Vec<String>,
    pub study: StudyFile,
}

impl Contents {
    /// Sorts `dir`'s entries for a run (or aggregate) of `study`. A
    /// manifest that does not load is refused: without it nothing in the
    /// folder can be told to be the tool's.
    pub fn of(dir: &Path, study: &Study) -> anyhow::Result<Contents> {
        let manifest = match dir.join(MANIFEST).exists() {
            true => Some(Manifest::load(dir).context(
                "this folder's manifest tells which of its files are scara-mc's: restore it, or choose another folder",
            )?),
            false => None,
        };
        let ours = manifest.is_some();
        let mut c = Contents { study: StudyFile::Absent, manifest, own: Vec::new(), foreign: Vec::new() };
        for (name, path) in entries(dir)? {
            let kind = std::fs::symlink_metadata(&path).map_err(|e| io::explain(e, "reading", &path))?.file_type();
            match name.as_str() {
                io::LOCK_FILE => {}
                _ if is_temp(&name) && !kind.is_dir() => c.own.push(path),
                "study.toml" => c.study = study_file(&path, study, c.manifest.as_ref()),
                "parts" if kind.is_dir() => c.sort_subfolder(&path, "parts", |n| is_part_name(n) || is_temp(n))?,
                sub @ ("figures" | "answers") if kind.is_dir() => {
                    let listed = c.manifest.as_ref().map(|m| m.published.clone()).unwrap_or_default();
                    c.sort_subfolder(&path, sub, |n| is_temp(n) || listed.contains_key(&format!("{sub}/{n}")))?
                }
                n if ours && OWN_FILES.contains(&n) && !kind.is_dir() => c.own.push(path),
                _ => c.foreign.push(name),
            }
        }
        if c.study == StudyFile::Foreign {
            c.foreign.push("study.toml".into());
        }
        if c.study == StudyFile::OwnCopy {
            c.own.push(dir.join("study.toml"));
        }
        Ok(c)
    }

    /// A subfolder scara-mc writes: the files `own` accepts are its, the
    /// others not; the folder itself is its when nothing else is in it.
    fn sort_subfolder(&mut self, dir: &Path, name: &str, own: impl Fn(&str) -> bool) -> anyhow::Result<()> {
        let before = self.foreign.len();
        for (n, path) in entries(dir)? {
            let is_file = std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_file());
            match (self.manifest.is_some() || is_temp(&n)) && is_file && own(&n) {
                true => self.own.push(path),
                false => self.foreign.push(format!("{name}/{n}")),
            }
        }
        if self.foreign.len() == before {
            self.own.push(dir.to_path_buf());
        }
        Ok(())
    }

    /// Whether the folder holds nothing but a run's own leftovers from
    /// before its first manifest (an empty parts/, temporary files).
    pub fn is_empty_enough(&self) -> bool {
        self.manifest.is_none() && self.foreign.is_empty() && self.study != StudyFile::OwnCopy
    }

    /// Removes scara-mc's own files and folders (never the lock, the
    /// user's study file or anything foreign).
    pub fn remove_own(&self) -> anyhow::Result<()> {
        for p in &self.own {
            let removed = match std::fs::symlink_metadata(p) {
                Ok(m) if m.is_dir() => std::fs::remove_dir(p),
                Ok(_) => std::fs::remove_file(p),
                Err(_) => Ok(()),
            };
            removed.map_err(|e| io::explain(e, "removing", p))?;
        }
        Ok(())
    }

    /// The foreign entries in words: the first ten named, the rest counted.
    pub fn foreign_list(&self) -> String {
        let mut names: Vec<String> = self.foreign.iter().take(10).cloned().collect();
        if self.foreign.len() > 10 {
            names.push(format!("and {} more", self.foreign.len() - 10));
        }
        names.join(", ")
    }

    /// Refuses a foreign study.toml: the run's copy of the study belongs there.
    pub fn check_study_place(&self, dir: &Path) -> anyhow::Result<()> {
        if self.study == StudyFile::Foreign {
            bail!(
                "{} is neither the study being run nor a copy scara-mc wrote, and a run keeps its copy of the study there: move that file, or choose another folder (even --force leaves it alone)",
                dir.join("study.toml").display()
            );
        }
        Ok(())
    }
}

/// The entries of `dir` (name, path), sorted by name.
fn entries(dir: &Path) -> anyhow::Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| io::explain(e, "reading", dir))? {
        let e = e.map_err(|e| io::explain(e, "reading", dir))?;
        out.push((e.file_name().to_string_lossy().into_owned(), e.path()));
    }
    out.sort();
    Ok(out)
}

/// What `path` (a folder's study.toml) is to a run of `study`.
fn study_file(path: &Path, study: &Study, manifest: Option<&Manifest>) -> StudyFile {
    let bytes = io::read_input(path, io::MAX_STUDY_BYTES).ok();
    // Our unchanged copy stays ours, even when this run's study has the same text.
    let unchanged_copy =
        manifest.is_some_and(|m| m.study_copy && bytes.as_ref().is_some_and(|b| checksum::sha256(b) == m.study_sha256));
    if same_file(path, &study.path) {
        StudyFile::TheStudy
    } else if unchanged_copy {
        StudyFile::OwnCopy
    } else if bytes.is_some_and(|b| b == study.source.as_bytes()) {
        StudyFile::TheStudy
    } else if manifest.is_some_and(|m| m.study_copy) {
        StudyFile::OwnCopy
    } else {
        StudyFile::Foreign
    }
}

/// Whether two paths name one file (device and inode).
pub fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// How far a folder is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FolderState {
    /// Its final files are published and vouched for.
    Finished,
    /// A shard (`--shard K/N`) with `done` of its `total` chunks.
    Shard { done: usize, total: usize },
    /// A run (not a shard) with `done` of its `total` chunks and nothing published.
    Unfinished { done: usize, total: usize },
}

/// What [`verify_folder`] found: a line per file or part that matched, and
/// how far the folder is.
#[derive(Debug)]
pub struct Verified {
    pub lines: Vec<String>,
    pub state: FolderState,
    /// Notes that are not failures (the user's study file edited since).
    pub notes: Vec<String>,
}

/// [`verify_folder`]'s lines: Ok where everything present matches (an
/// unfinished folder included; [`verify_folder`] says how far it is).
pub fn verify(dir: &Path) -> anyhow::Result<Vec<String>> {
    Ok(verify_folder(dir)?.lines)
}

/// Checks a folder end to end: the manifest must be there and load; each
/// part it lists that is a file of its own against its checksum and label;
/// each published file (run.json included) against the ledger, a missing
/// one failing; run.json's own list against the ledger; and a folder with
/// final files but an empty ledger fails. The error lists every failure.
pub fn verify_folder(dir: &Path) -> anyhow::Result<Verified> {
    if !dir.is_dir() {
        bail!("{}: no such folder (give the --out folder of a run)", dir.display());
    }
    if !dir.join(MANIFEST).exists() {
        if dir.join(RUN_JSON).exists() {
            bail!(
                "{} has a run.json but no {MANIFEST}: the manifest holds run.json's checksum, so nothing vouches for these files; copy manifest.json with them",
                dir.display()
            );
        }
        bail!("{} holds no scara-mc output (no {MANIFEST})", dir.display());
    }
    let m = Manifest::load(dir)?;
    let (mut ok, mut bad, mut notes) = (Vec::new(), Vec::new(), Vec::new());
    check_parts(dir, &m, &mut ok, &mut bad);
    if m.replaying {
        bad.push(
            "an aggregate replaying the rounds of a stop = \"when_answered\" run was stopped before it found its stop: its files are an earlier round's; aggregate the shards again".to_string(),
        );
    }
    if m.published.is_empty() {
        let stray: Vec<&str> =
            [RUN_JSON, "summary.parquet", "runs.parquet"].into_iter().filter(|f| dir.join(f).exists()).collect();
        if !stray.is_empty() {
            bad.push(format!(
                "{} {} there, but the manifest lists no published file (its list was emptied, or the run was killed while publishing): resume the run to publish again",
                stray.join(", "),
                if stray.len() == 1 { "is" } else { "are" }
            ));
        }
    } else {
        check_published(dir, &m, &mut ok, &mut bad);
    }
    if !m.study_copy {
        let p = dir.join("study.toml");
        if p.exists() && !io::sha256_file(&p).is_ok_and(|h| h == m.study_sha256) {
            notes.push(format!(
                "{} (the study file itself, not a copy) was edited since the run read it: its text is not what ran",
                p.display()
            ));
        }
    }
    if !bad.is_empty() {
        bail!(
            "{} of {} checks failed in {}:\n  {}\nresume the run (`scara-mc run STUDY --out DIR --resume`) to compute damaged parts and publish again, or copy the files again",
            bad.len(),
            bad.len() + ok.len(),
            dir.display(),
            bad.join("\n  ")
        );
    }
    let total = m.own_chunks().count();
    let done = m.own_chunks().filter(|c| m.done.contains(c)).count();
    let state = match (m.is_published(), m.shard.1 > 1) {
        (true, _) => FolderState::Finished,
        (false, true) => FolderState::Shard { done, total },
        (false, false) => FolderState::Unfinished { done, total },
    };
    if let FolderState::Unfinished { done, total } = state {
        ok.push(format!("unfinished: {done} of {total} chunks done, nothing published yet"));
    }
    Ok(Verified { lines: ok, state, notes })
}

/// The parts kept as files of their own (a shard's, a resumed run's).
fn check_parts(dir: &Path, m: &Manifest, ok: &mut Vec<String>, bad: &mut Vec<String>) {
    // An aggregate's parts are its shards'; a finished run's inline
    // parts are inside runs.parquet, checked whole with the ledger.
    // A finished run that keeps no rows has removed its parts.
    let own = m.done.iter().filter(|_| m.sources.is_empty() && !m.parts_removed).map(|&c| m.part(dir, c));
    for part in own.filter(|p| !(m.is_published() && p.inline.is_some())) {
        let sums = part.sums.clone();
        let kinds = [
            Some(PartKind::Runs),
            sums.as_ref().and_then(|s| s.tally.as_ref()).map(|_| PartKind::Tally),
            sums.as_ref().and_then(|s| s.alarms.as_ref()).map(|_| PartKind::Alarms),
            sums.as_ref().and_then(|s| s.sample.as_ref()).map(|_| PartKind::Sample),
        ];
        for kind in kinds.into_iter().flatten() {
            match part.read(kind) {
                Ok(_) => ok.push(format!("ok       {} part of chunk {}", kind.name(), part.chunk)),
                Err(e) => bad.push(format!("{e:#}")),
            }
        }
    }
}

/// Every published file against the ledger, and run.json's list against it.
fn check_published(dir: &Path, m: &Manifest, ok: &mut Vec<String>, bad: &mut Vec<String>) {
    if !m.is_published() {
        bad.push(format!("the manifest's list of published files lacks {RUN_JSON}"));
    }
    for (name, record) in &m.published {
        match unvouched(dir, name, record) {
            Some(why) => bad.push(why),
            None => ok.push(format!("ok       {name}")),
        }
    }
    let listed = std::fs::read(dir.join(RUN_JSON))
        .ok()
        .and_then(|t| serde_json::from_slice::<serde_json::Value>(&t).ok())
        .and_then(|v| v["files"].as_object().cloned());
    match listed {
        Some(files) if !files.is_empty() => {
            for (name, listed) in files {
                if m.published.get(&name).is_none_or(|r| Some(r.checksum.as_str()) != listed.as_str()) {
                    bad.push(format!("{RUN_JSON} lists {name} with a checksum the manifest does not record"));
                }
            }
        }
        _ if dir.join(RUN_JSON).exists() => bad.push(format!("{RUN_JSON} lists no files")),
        _ => {}
    }
}

/// Why the file `name` in `dir` is not vouched for by its ledger entry
/// (unreadable, its bytes changed, or written from unchecked inputs); None
/// when it is. `verify` and the readers judge a file alike.
fn unvouched(dir: &Path, name: &str, record: &Published) -> Option<String> {
    let Some(hash) = FileHash::of(&record.checksum) else {
        return Some(format!(
            "{name}: the manifest records its checksum in a form this version does not know ({}); a later scara-mc may have written it",
            record.checksum
        ));
    };
    match io::checksum_file(&dir.join(name), hash) {
        Err(e) => Some(format!("{e:#}")),
        Ok(h) if h != record.checksum => Some(format!(
            "{name}: its bytes do not match the checksum recorded when `{}` wrote it (damaged or edited)",
            record.by
        )),
        Ok(_) if record.unverified => Some(format!(
            "{name}: `{} --no-verify` wrote it from inputs that were not checked: nothing vouches for it",
            record.by
        )),
        Ok(_) => None,
    }
}

/// Whether a reader checks what it reads ([`Check::Verify`], the default)
/// or reads it as it is (`--no-verify`: [`Check::Trust`], and what it then
/// writes is marked unverified in the ledger).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Check {
    #[default]
    Verify,
    Trust,
}

/// A finished folder opened for a command that reads its files and writes
/// its own beside them: the folder's write lock, held while this lives,
/// and its ledger.
pub struct Inputs {
    dir: PathBuf,
    check: Check,
    manifest: Option<Manifest>,
    _lock: Option<FolderLock>,
}

/// The message for a folder that is not there, the same for every reader.
pub fn no_such_folder(dir: &Path) -> anyhow::Error {
    anyhow::anyhow!("{}: no such folder (give the --out folder of a finished run)", dir.display())
}

impl Inputs {
    /// Opens `dir` for `command`: takes its write lock, and with
    /// [`Check::Verify`] requires a finished folder and checks each of
    /// `names` that is listed or present against the ledger (the first
    /// that fails is refused, named). With [`Check::Trust`] it checks nothing.
    pub fn open(dir: &Path, names: &[&str], check: Check) -> anyhow::Result<Inputs> {
        if !dir.is_dir() {
            return Err(no_such_folder(dir));
        }
        let lock = FolderLock::acquire(dir, true)?;
        let mut inputs = Inputs::check(dir, names, check)?;
        inputs._lock = Some(lock);
        Ok(inputs)
    }

    /// [`Inputs::open`] without the lock: for a caller that only reads, or
    /// that holds the folder's lock already.
    pub fn check(dir: &Path, names: &[&str], check: Check) -> anyhow::Result<Inputs> {
        if !dir.is_dir() {
            return Err(no_such_folder(dir));
        }
        let manifest = match Manifest::load(dir) {
            Ok(m) => Some(m),
            Err(_) if check == Check::Trust => None,
            Err(e) if dir.join(MANIFEST).exists() => return Err(e.context(unverifiable(dir))),
            Err(_) => bail!(
                "{} holds no finished scara-mc run (no {MANIFEST}): run a study into it first, or finish one with `scara-mc run STUDY --out {} --resume`",
                dir.display(),
                dir.display()
            ),
        };
        let inputs = Inputs { dir: dir.to_path_buf(), check, manifest, _lock: None };
        if check == Check::Verify {
            let m = inputs.manifest.as_ref().expect("loaded");
            if !m.is_published() {
                bail!(
                    "{} is unfinished (nothing is published yet): finish it with `scara-mc run STUDY --out {} --resume`",
                    dir.display(),
                    dir.display()
                );
            }
            for name in names {
                inputs.check_one(name)?;
            }
        }
        Ok(inputs)
    }

    /// Checks one file against the ledger (where it is listed or present).
    fn check_one(&self, name: &str) -> anyhow::Result<()> {
        let path = self.dir.join(name);
        let Some(m) = self.manifest.as_ref() else { return Ok(()) };
        let Some(record) = m.published.get(name) else {
            if path.exists() {
                bail!(
                    "{} is not a file the folder's manifest vouches for (not written by scara-mc, or by a command stopped before it recorded it): {}",
                    path.display(),
                    unverifiable(&self.dir)
                );
            }
            return Ok(());
        };
        if let Some(why) = unvouched(&self.dir, name, record) {
            bail!("in {}: {why}. {}", self.dir.display(), unverifiable(&self.dir));
        }
        Ok(())
    }

    /// Whether the inputs were read unchecked (`--no-verify`).
    pub fn unverified(&self) -> bool {
        self.check == Check::Trust
    }

    /// Records files `by` wrote into the folder (paths in it) in its ledger.
    pub fn record(&mut self, files: &[PathBuf], by: &str) -> anyhow::Result<()> {
        let Ok(mut m) = Manifest::load(&self.dir) else { return Ok(()) };
        let mut named = Vec::new();
        for f in files {
            let name = f.strip_prefix(&self.dir).unwrap_or(f).to_string_lossy().into_owned();
            named.push((name, io::checksum_file(f, FileHash::Blake3)?));
        }
        m.publish(named, by, self.unverified());
        m.save(&self.dir)?;
        self.manifest = Some(m);
        Ok(())
    }
}

fn unverifiable(dir: &Path) -> String {
    format!(
        "`scara-mc verify {}` checks the whole folder; pass --no-verify to read it anyway (what is written then is marked unverified)",
        dir.display()
    )
}

/// Panics while `guarded` runs are not printed (they become its error).
static GUARDED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Runs `f`, a command that reads `dir`'s files, turning a panic (a damaged
/// file read with `--no-verify` can make the Parquet decoder panic) into an
/// error that names the folder and says what to do.
pub fn guarded<T>(dir: &Path, f: impl FnOnce() -> anyhow::Result<T>) -> anyhow::Result<T> {
    use std::sync::atomic::Ordering;
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if GUARDED.load(Ordering::SeqCst) == 0 {
                default(info);
            }
        }));
    });
    GUARDED.fetch_add(1, Ordering::SeqCst);
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    GUARDED.fetch_sub(1, Ordering::SeqCst);
    result.unwrap_or_else(|panic| {
        let why = panic
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default();
        bail!(
            "reading {} failed ({why}): one of its files is damaged or not scara-mc's; `scara-mc verify {}` names it",
            dir.display(),
            dir.display()
        )
    })
}
