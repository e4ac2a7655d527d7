//! A study's final files made from its chunks' parts: `runs.parquet` (and
//! `alarms.parquet`) as the parts appended whole, the summary and detection
//! tables from their counts. Every final file is written in full under a
//! temporary name and published with the others only when all are complete
//! ([`crate::io::Publication`]), so a run or resume that fails leaves the
//! folder's earlier files as they were. The final files depend only on the
//! parts, so a resumed run, or shards merged by `aggregate`, give the same
//! bytes as one uninterrupted run.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use indicatif::ProgressBar;
use polars::prelude::*;

use crate::checksum::Hashed;
use crate::io::{self, Publication};
use crate::results::detection::ALARMS;
use crate::results::folder::{InlinePart, PartKind, PartRef};
use crate::results::summary::SummaryTable;
use crate::results::tally::{DetectionTable, Tally};
use crate::results::{aggregate, detection, pages, table};
use crate::study::Study;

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
    concat: Option<pages::FileConcat<Hashed<std::fs::File>>>,
    /// Left in place when unfinished (it holds parts a resume reads back).
    keep_unfinished: bool,
}

impl GrowingFile {
    pub fn create(dest: &Path) -> anyhow::Result<GrowingFile> {
        let tmp = crate::io::temp_beside(dest);
        let file = io::create_new(&tmp).map_err(|e| io::explain(e, "creating", &tmp))?;
        let handle = file.try_clone()?;
        // A part is one write: nothing waits in a buffer once `append` returns.
        let concat = Some(pages::FileConcat::new(Hashed::new(file)));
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
        let appended = if listed { concat.append(&part) } else { concat.append_unlisted(&part) };
        let range = appended.map_err(|e| match e.downcast::<std::io::Error>() {
            Ok(e) => io::explain(e, "writing", &self.tmp),
            Err(e) => e,
        })?;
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

    /// Writes the footer, syncs the file and stages it in `publication`
    /// (with its checksum) to be renamed into place with the others.
    pub fn finish(mut self, publication: &mut Publication) -> anyhow::Result<()> {
        let file = self.concat.take().expect("not finished").finish()?;
        let Some(file) = file else { bail!("no parts for {}", self.dest.display()) };
        publication.timing.write += file.write_seconds;
        publication.timing.hash += file.hash_seconds;
        let (file, checksum) = file.finish();
        let t = std::time::Instant::now();
        file.sync_all().map_err(|e| io::explain(e, "writing", &self.tmp))?;
        publication.timing.sync += t.elapsed().as_secs_f64();
        publication.add(self.tmp.clone(), &self.dest, checksum, self.keep_unfinished);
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
/// its file's bytes (labelled, [`crate::results::folder::EncodedChunk`]).
pub struct ChunkParts<'f> {
    pub chunk: u64,
    pub runs: (&'f DataFrame, polars_buffer::Buffer<u8>),
    /// The chunk's cells' summary states, where the study keeps no rows
    /// (the runs part is then these states; the summary merges them
    /// rather than summarising the rows again).
    pub states: Option<&'f DataFrame>,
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
            // A study that keeps no rows grows no file.
            Some(dir) if study.write_runs() => {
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
            _ => None,
        };
        Ok(Summaries {
            runs: SummaryTable::new(study),
            detection: evaluates.then(|| DetectionTable::new(study)),
            diverged: 0,
            files,
        })
    }

    /// Takes the next chunk's parts; returns where they now lie in the
    /// growing files (None without files). The summary and the files take
    /// them side by side (the appends' hashing and writing are as long as
    /// the summary), so a chunk written while no other work waits, as the
    /// last one is, takes both workers.
    pub fn push(&mut self, parts: ChunkParts) -> anyhow::Result<Option<InlinePart>> {
        let ChunkParts { chunk, runs: (runs, runs_bytes), states, tally, alarms } = parts;
        let (tally, tally_bytes) = tally.unzip();
        let Summaries { runs: table, detection, diverged, files } = self;
        let summarise = || -> anyhow::Result<()> {
            match states {
                Some(states) => *diverged += table.push_states(states)? as usize,
                None => add_runs(table, diverged, runs)?,
            }
            tally.map_or(Ok(()), |t| add_tally(detection, t))
        };
        let store = || -> anyhow::Result<Option<InlinePart>> {
            let Some((runs_file, alarms_file)) = files.as_mut() else { return Ok(None) };
            let mut p = InlinePart::at(chunk, runs_file.append(runs_bytes, true)?);
            if let Some(bytes) = tally_bytes {
                p.tally = Some(runs_file.append(bytes, false)?.into());
            }
            if let (Some(file), Some(bytes)) = (alarms_file.as_mut(), alarms) {
                p.alarms = Some(file.append(bytes, true)?.into());
            }
            Ok(Some(p))
        };
        // The appends first: their write-back then starts before the summary.
        let (stored, summarised) = rayon::join(store, summarise);
        summarised?;
        stored
    }

    /// The growing files' (temporary) names: runs, alarms (None without files).
    pub fn file_names(&self) -> Option<(String, Option<String>)> {
        self.files.as_ref().map(|(runs, alarms)| (runs.temp_name(), alarms.as_ref().map(|a| a.temp_name())))
    }

    fn push_runs(&mut self, runs: &DataFrame) -> anyhow::Result<()> {
        add_runs(&mut self.runs, &mut self.diverged, runs)
    }

    fn push_tally(&mut self, tally: Tally) -> anyhow::Result<()> {
        add_tally(&mut self.detection, tally)
    }
}

/// Adds a runs part to the summary and its lost runs to `diverged`.
fn add_runs(table: &mut SummaryTable, diverged: &mut usize, runs: &DataFrame) -> anyhow::Result<()> {
    *diverged += runs.column("diverged")?.bool()?.sum().unwrap_or(0) as usize;
    table.push(runs)
}

/// Adds a tally to the detection table (where the study evaluates).
fn add_tally(detection: &mut Option<DetectionTable>, tally: Tally) -> anyhow::Result<()> {
    match detection.as_mut() {
        Some(d) => d.push(tally),
        None => Ok(()),
    }
}

/// Writes the final files into `out` from the parts, in chunk order:
/// `runs.parquet` (one row group per part), `summary.parquet` and
/// `summary.csv`, and, when the study evaluates settings in one pass,
/// `detection.parquet` and `detection.csv` from the tally parts and
/// `alarms.parquet` from the alarm parts (when it keeps them). With `known`
/// (gathered while the parts were made, with the files grown in `out`) the
/// files only get their footers; otherwise the parts are read back (each
/// checked, [`PartRef::read`]), summarised and copied. Every file is staged
/// in `publication`, published by the caller.
pub fn finalize(
    study: &Study,
    parts: &[PartRef],
    out: &Path,
    bar: &ProgressBar,
    known: Option<Summaries>,
    publication: &mut Publication,
) -> anyhow::Result<Finalized> {
    let evaluates = study.context.evaluate.is_some();
    let mut copied = None;
    let summaries = match known {
        Some(mut s) => {
            match s.files.take() {
                Some((runs, alarms)) => {
                    runs.finish(publication)?;
                    if let Some(a) = alarms {
                        a.finish(publication)?;
                    }
                }
                None if study.write_runs() => bail!("summaries gathered without their files"),
                None => {}
            }
            s
        }
        None if !study.write_runs() => summaries_from_states(study, parts, bar)?,
        None => {
            let mut s = Summaries::new(study, None)?;
            // runs.parquet as a run that writes every part grows it: each
            // chunk's runs part, then its tally part (unlisted).
            let runs = |p: &PartRef| -> anyhow::Result<(Vec<u8>, Option<Vec<u8>>)> {
                Ok((p.read(PartKind::Runs)?, if evaluates { Some(p.read(PartKind::Tally)?) } else { None }))
            };
            let read = &mut |p: &DataFrame, tally: Option<&[u8]>| -> anyhow::Result<()> {
                s.push_runs(p)?;
                if let Some(bytes) = tally {
                    let frame = ParquetReader::new(Cursor::new(bytes)).finish()?;
                    s.push_tally(Tally::from_frame(study, &frame)?)?;
                }
                Ok(())
            };
            let (file, mut placed) = copy_parts(parts, &runs, &out.join("runs.parquet"), read, bar)?;
            file.finish(publication)?;
            if evaluates && study.write_alarms {
                let alarms = |p: &PartRef| Ok((p.read(PartKind::Alarms)?, None));
                let quiet = &ProgressBar::hidden();
                let (file, alarms) = copy_parts(parts, &alarms, &out.join(ALARMS), &mut |_, _| Ok(()), quiet)?;
                file.finish(publication)?;
                for (p, a) in placed.iter_mut().zip(alarms) {
                    p.alarms = Some((a.offset..a.offset + a.length).into());
                }
            }
            copied = Some(placed);
            s
        }
    };
    if study.sample_runs().is_some() {
        sample_file(parts, out)?.finish(publication)?;
    }
    let diverged = summaries.diverged;
    let mut summary = summaries.runs.finish()?;
    aggregate::add_excess_detection(&mut summary, study, &[])?;
    publication.write(&out.join("summary.parquet"), &table::parquet_bytes(&mut summary)?)?;
    publication.write(&out.join("summary.csv"), &table::csv_bytes(&mut summary)?)?;
    if let Some(table) = summaries.detection {
        let mut detection = table.finish()?;
        aggregate::add_excess_detection(&mut detection, study, &detection::SETTING_KEYS)?;
        publication.write(&out.join(detection::DETECTION), &table::parquet_bytes(&mut detection)?)?;
        publication.write(&out.join(detection::DETECTION_CSV), &table::csv_bytes(&mut detection)?)?;
    }
    Ok(Finalized { summary, diverged, copied })
}

/// What [`finalize`] made besides the staged files.
pub struct Finalized {
    pub summary: DataFrame,
    /// The runs that lost control.
    pub diverged: usize,
    /// Where the parts it copied into runs.parquet (and alarms.parquet)
    /// lie there, by chunk (None where it copied none).
    pub copied: Option<Vec<InlinePart>>,
}

/// The summaries of a study that keeps no rows, from its parts (each
/// chunk's runs part its cells' summary states, read in chunk order).
fn summaries_from_states<'a>(study: &'a Study, parts: &[PartRef], bar: &ProgressBar) -> anyhow::Result<Summaries<'a>> {
    let mut s = Summaries::new(study, None)?;
    for p in parts {
        let decode = |bytes: Vec<u8>, what: &str| {
            ParquetReader::new(Cursor::new(bytes))
                .finish()
                .map_err(anyhow::Error::from)
                .with_context(|| format!("decoding the {what} part of chunk {} in {}", p.chunk, p.dir.display()))
        };
        s.diverged += s.runs.push_states(&decode(p.read(PartKind::Runs)?, "runs")?)? as usize;
        if study.context.evaluate.is_some() {
            s.push_tally(Tally::from_frame(study, &decode(p.read(PartKind::Tally)?, "tally")?)?)?;
        }
        bar.inc(1);
    }
    Ok(s)
}

/// runs.parquet of a study that keeps a sample of its rows: each chunk's
/// sample part that holds a row, appended whole in chunk order.
fn sample_file(parts: &[PartRef], out: &Path) -> anyhow::Result<GrowingFile> {
    let mut file = GrowingFile::create(&out.join("runs.parquet"))?;
    for p in parts {
        let bytes = p.read(PartKind::Sample)?;
        let rows = ParquetReader::new(Cursor::new(bytes.as_slice()))
            .num_rows()
            .map_err(anyhow::Error::from)
            .with_context(|| format!("reading the sample part of chunk {} in {}", p.chunk, p.dir.display()))?;
        if rows > 0 {
            file.append(bytes.into(), true)?;
        }
    }
    Ok(file)
}

/// The bytes of a part to copy, and of one to keep after it unlisted.
type PartBytes = (Vec<u8>, Option<Vec<u8>>);

/// Takes each copied part, decoded, with the bytes kept after it.
type ReadPart<'r> = dyn FnMut(&DataFrame, Option<&[u8]>) -> anyhow::Result<()> + 'r;

/// Concatenates the files `bytes` gives for `parts` (in order) into the
/// Parquet file `dest` on a thread of its own (each second file unlisted
/// after its part), while this one decodes each part for `read` (with the
/// second file's bytes). A bounded channel keeps at most two parts in memory.
/// Returns the file unfinished: only a copy that read every part is
/// finished (and published); one that failed is removed when dropped.
/// With it, where each part (and the second file after it) now lies.
fn copy_parts(
    parts: &[PartRef],
    bytes: &(dyn Fn(&PartRef) -> anyhow::Result<PartBytes> + Sync),
    dest: &Path,
    read: &mut ReadPart,
    bar: &ProgressBar,
) -> anyhow::Result<(GrowingFile, Vec<InlinePart>)> {
    use polars_buffer::Buffer;
    if parts.is_empty() {
        bail!("no parts to aggregate");
    }
    let file = GrowingFile::create(dest)?;
    std::thread::scope(|scope| -> anyhow::Result<(GrowingFile, Vec<InlinePart>)> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<(u64, Buffer<u8>, Option<Buffer<u8>>)>(1);
        let writer = scope.spawn(move || -> anyhow::Result<(GrowingFile, Vec<InlinePart>)> {
            let (mut file, mut placed) = (file, Vec::new());
            for (chunk, bytes, unlisted) in rx {
                let mut p = InlinePart::at(chunk, file.append(bytes, true)?);
                if let Some(b) = unlisted {
                    p.tally = Some(file.append(b, false)?.into());
                }
                placed.push(p);
            }
            Ok((file, placed))
        });
        let mut result = Ok(());
        for p in parts {
            let step = (|| -> anyhow::Result<()> {
                let (listed, unlisted) = bytes(p)?;
                let (listed, unlisted) = (Buffer::from(listed), unlisted.map(Buffer::from));
                let part = ParquetReader::new(Cursor::new(listed.as_slice()))
                    .finish()
                    .map_err(anyhow::Error::from)
                    .with_context(|| format!("decoding the part of chunk {} in {}", p.chunk, p.dir.display()))?;
                if tx.send((p.chunk, listed, unlisted.clone())).is_err() {
                    return Ok(()); // the writer failed: its error is reported below
                }
                read(&part, unlisted.as_ref().map(|b| b.as_slice()))
                    .with_context(|| format!("decoding the tally part of chunk {} in {}", p.chunk, p.dir.display()))?;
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
