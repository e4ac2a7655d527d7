//! File output that never leaves a half-written file behind: single files
//! written under a temporary name and renamed, final files published
//! together ([`Publication`]), one writer per folder ([`FolderLock`]), and
//! I/O errors that name the path and say what to do.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::anyhow;

use crate::checksum::{FileHash, FileHasher, file_checksum};

/// Writes `bytes` to a temporary file beside `path`, syncs it, then renames
/// it over `path`: readers see the old file or the new one, never a part.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    write_renamed(path, bytes, true)
}

/// [`write_atomic`] without the sync: for a run's parts, where waiting for
/// the disk on every chunk costs more than the rare recomputation after a
/// power cut (each part's checksum is in the manifest; a resumed run checks
/// every part and computes again the chunks whose part fails).
pub fn write_atomic_unsynced(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    write_renamed(path, bytes, false)
}

/// The temporary name a file is written under before it is renamed to
/// `path`: hidden, beside it, and this process's own.
pub fn temp_beside(path: &Path) -> PathBuf {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    dir.join(format!(".{name}.tmp{}", std::process::id()))
}

fn write_renamed(path: &Path, bytes: &[u8], sync: bool) -> anyhow::Result<()> {
    let tmp = temp_beside(path);
    write_file(&tmp, bytes, sync)?;
    rename(&tmp, path)
}

fn write_file(path: &Path, bytes: &[u8], sync: bool) -> anyhow::Result<()> {
    let result = (|| {
        let mut f = create_new(path)?;
        f.write_all(bytes)?;
        if sync {
            f.sync_all()?;
        }
        Ok(())
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(path);
        explain(e, "writing", path)
    })
}

/// Creates `path` as a new, empty file, never through a symbolic link: a
/// leftover of the same name (a killed process with this PID) is removed
/// first, and the file is opened with `O_CREAT | O_EXCL | O_NOFOLLOW`, so a
/// link planted there fails the open instead of redirecting the write.
pub fn create_new(path: &Path) -> std::io::Result<std::fs::File> {
    use std::os::unix::fs::OpenOptionsExt;
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
        _ => {}
    }
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create_new(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(path)
}

/// The most bytes a study file may have (200,000 cases are about 20 MB).
pub const MAX_STUDY_BYTES: u64 = 256 << 20;
/// The most bytes a weights file may have (the paper's nets are about 20 kB).
pub const MAX_WEIGHTS_BYTES: u64 = 16 << 20;
/// The most bytes a calibration file, a training file or an input table may have.
pub const MAX_TABLE_BYTES: u64 = 256 << 20;

/// The bytes of the input file `path`, refused unless it is a regular file
/// (not a FIFO, a device such as /dev/zero or /dev/urandom, or a socket) of
/// at most `limit` bytes: checked before it is opened, again on the open
/// file (opened without blocking, so a FIFO swapped in cannot hang it), and
/// read with a cap, so a file that grows meanwhile is cut off at `limit`.
pub fn read_input(path: &Path, limit: u64) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    use std::os::unix::fs::OpenOptionsExt;
    check_input(&std::fs::metadata(path)?, limit)?;
    let file = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NONBLOCK | libc::O_CLOEXEC).open(path)?;
    let meta = file.metadata()?;
    check_input(&meta, limit)?;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(limit + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(too_large(limit));
    }
    Ok(bytes)
}

/// [`read_input`] as UTF-8 text.
pub fn read_input_text(path: &Path, limit: u64) -> std::io::Result<String> {
    String::from_utf8(read_input(path, limit)?).map_err(|e| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("is not UTF-8 text (byte {} is not)", e.utf8_error().valid_up_to()),
        )
    })
}

fn check_input(meta: &std::fs::Metadata, limit: u64) -> std::io::Result<()> {
    use std::os::unix::fs::FileTypeExt;
    let t = meta.file_type();
    if t.is_dir() {
        return Err(std::io::Error::from(std::io::ErrorKind::IsADirectory));
    }
    if !t.is_file() {
        let what = if t.is_fifo() {
            "a FIFO"
        } else if t.is_char_device() || t.is_block_device() {
            "a device"
        } else {
            "a socket"
        };
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("is {what}, not a regular file: give a file"),
        ));
    }
    if meta.len() > limit {
        return Err(too_large(limit));
    }
    Ok(())
}

fn too_large(limit: u64) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::FileTooLarge,
        format!("is larger than the {} an input file of this kind may have", bytes(limit)),
    )
}

pub fn rename(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::rename(from, to).map_err(|e| explain(e, "renaming into place", to))
}

/// An I/O error as a message that names the path and the next step.
pub fn explain(e: std::io::Error, doing: &str, path: &Path) -> anyhow::Error {
    use std::io::ErrorKind as K;
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let hint = match e.kind() {
        K::StorageFull | K::QuotaExceeded => format!(
            "the disk holding {} is full: free space there, or choose another --out (the finished chunks are kept; continue with --resume)",
            dir.display()
        ),
        K::NotADirectory => format!("a part of {} is a file, not a folder: choose another path", path.display()),
        K::IsADirectory => format!("{} is a folder: choose a file name", path.display()),
        K::PermissionDenied | K::ReadOnlyFilesystem => {
            format!("{} cannot be written by this user: choose a folder you can write", dir.display())
        }
        K::NotFound => format!("{} does not exist (was it removed while this ran?)", path.display()),
        K::FileTooLarge => "the file size limit of this shell (`ulimit -f`) or of the file system stops the write: raise it, or choose another --out (the finished chunks are kept; continue with --resume)".to_string(),
        _ if e.raw_os_error() == Some(libc::ELOOP) => format!(
            "{} is a symbolic link where scara-mc writes a file of its own, and a link is never followed there: remove it",
            path.display()
        ),
        _ => String::new(),
    };
    match hint.is_empty() {
        true => anyhow!("{doing} {}: {e}", path.display()),
        false => anyhow!("{doing} {}: {e}; {hint}", path.display()),
    }
}

/// The checksum of the file at `path` in the form of `hash`, read in
/// pieces: [`FileHash::of`] a recorded checksum gives the one to compare
/// it with.
pub fn checksum_file(path: &Path, hash: FileHash) -> anyhow::Result<String> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| explain(e, "reading", path))?;
    let mut h = FileHasher::new(hash);
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(|e| explain(e, "reading", path))?;
        if n == 0 {
            return Ok(h.finish());
        }
        h.update(&buf[..n]);
    }
}

/// The SHA-256 of the file at `path` (the study's identity).
pub fn sha256_file(path: &Path) -> anyhow::Result<String> {
    checksum_file(path, FileHash::Sha256)
}

/// Final files written in full under temporary names, then renamed into
/// place together by [`Publication::commit`]: a run that fails before it
/// publishes nothing, and leaves its folder's earlier files as they were.
/// What is not committed is removed when the publication is dropped.
#[derive(Default)]
pub struct Publication {
    staged: Vec<Staged>,
    pub timing: PublishTiming,
}

/// Where the final files' time went, in seconds (run.json's
/// `publish_seconds`): writing the growing files' parts and hashing them
/// (while the chunks ran), syncing them at the end, and writing the small
/// files whole (synced). The renames come after run.json and are not in it.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct PublishTiming {
    pub write: f64,
    pub hash: f64,
    pub sync: f64,
    pub small_files: f64,
}

/// One staged file: its temporary path, its destination, its checksum
/// ([`file_checksum`]), and
/// whether the temporary file is kept when not published (it holds parts a
/// resume reads back).
struct Staged {
    tmp: PathBuf,
    dest: PathBuf,
    checksum: String,
    keep: bool,
}

impl Publication {
    pub fn new() -> Publication {
        Publication::default()
    }

    /// Writes `bytes` (synced) under a temporary name beside `dest`.
    pub fn write(&mut self, dest: &Path, bytes: &[u8]) -> anyhow::Result<()> {
        let t = std::time::Instant::now();
        let tmp = temp_beside(dest);
        write_file(&tmp, bytes, true)?;
        self.add(tmp, dest, file_checksum(bytes), false);
        self.timing.small_files += t.elapsed().as_secs_f64();
        Ok(())
    }

    /// Takes a file written (and synced) elsewhere, to be renamed to `dest`;
    /// with `keep`, it stays under its temporary name when not published.
    pub fn add(&mut self, tmp: PathBuf, dest: &Path, checksum: String, keep: bool) {
        self.staged.push(Staged { tmp, dest: dest.to_path_buf(), checksum, keep });
    }

    /// Each staged file's name with its checksum, in the order staged.
    pub fn staged(&self) -> Vec<(String, String)> {
        self.staged.iter().map(|s| (file_name(&s.dest), s.checksum.clone())).collect()
    }

    /// Renames every staged file into place, in the order staged; returns
    /// each destination's file name with its checksum.
    pub fn commit(mut self) -> anyhow::Result<Vec<(String, String)>> {
        let mut published = Vec::new();
        for s in std::mem::take(&mut self.staged) {
            rename(&s.tmp, &s.dest)?;
            published.push((file_name(&s.dest), s.checksum));
        }
        Ok(published)
    }
}

impl Drop for Publication {
    fn drop(&mut self) {
        for s in self.staged.iter().filter(|s| !s.keep) {
            let _ = std::fs::remove_file(&s.tmp);
        }
    }
}

fn file_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

/// The file in an output folder that its one writer holds locked.
pub const LOCK_FILE: &str = ".scara-mc.lock";

/// An advisory lock (`flock`) on a folder's [`LOCK_FILE`], held for as
/// long as this value lives; the system releases it when the process
/// ends, however it ends, so a killed run leaves no stale lock.
pub struct FolderLock {
    _file: std::fs::File,
}

impl FolderLock {
    /// The folder's lock for its one writer (`exclusive`), or one of its
    /// readers; refused, naming the holder's PID, while another process
    /// holds it in the other way (or both write).
    pub fn acquire(dir: &Path, exclusive: bool) -> anyhow::Result<FolderLock> {
        use std::io::{Read, Seek};
        use std::os::fd::AsRawFd;
        use std::os::unix::fs::OpenOptionsExt;
        let path = dir.join(LOCK_FILE);
        // Never through a link: a symlink planted here would have the PID
        // written into the file it points to.
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(&path)
            .map_err(|e| explain(e, "opening the lock", &path))?;
        if !file.metadata().is_ok_and(|m| m.is_file()) {
            anyhow::bail!("{} is not a plain file: remove it (it is scara-mc's lock file)", path.display());
        }
        let op = if exclusive { libc::LOCK_EX } else { libc::LOCK_SH };
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(file.as_raw_fd(), op | libc::LOCK_NB) } != 0 {
            // Held by readers only (`aggregate` reading a shard, say) when a
            // shared lock still succeeds: the PID in the file is then the
            // last writer's, long gone, and is not named.
            // SAFETY: as above; a shared lock taken here is released with the file.
            let readers = exclusive && unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_SH | libc::LOCK_NB) } == 0;
            if readers {
                anyhow::bail!(
                    "{} is being read by another process (`scara-mc aggregate` of this shard, say): a folder is written only while nothing reads it; wait for the reader to end, or choose another folder",
                    dir.display()
                );
            }
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            let holder = holder.trim();
            let who = if holder.is_empty() { "another process".to_string() } else { holder.to_string() };
            anyhow::bail!(
                "{} is in use by {who}: one process writes an output folder at a time; wait for it to end (or stop it), or choose another folder",
                dir.display()
            );
        }
        if exclusive {
            let me = format!("scara-mc (PID {})\n", std::process::id());
            file.set_len(0).and_then(|_| file.rewind()).and_then(|_| file.write_all(me.as_bytes())).ok();
        }
        Ok(FolderLock { _file: file })
    }
}

/// Free bytes for this user on the disk holding `dir` (None where unknown).
pub fn free_disk(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs fills the struct it is given for a valid C path.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    (unsafe { libc::statvfs(c.as_ptr(), &mut s) } == 0).then(|| s.f_bavail as u64 * s.f_frsize as u64)
}

/// The memory the system can give without swapping (MemAvailable), in bytes.
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Creates `dir` (and its parents), with the error explained.
pub fn create_dir(dir: &Path) -> anyhow::Result<()> {
    match std::fs::create_dir_all(dir) {
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists || dir.is_file() => {
            Err(anyhow!("creating {}: {e}; it is a file, not a folder: name a folder", dir.display()))
        }
        r => r.map_err(|e| explain(e, "creating", dir)),
    }
}

/// Creates the tool's own subfolder `dir` (parts/, figures/), refusing a
/// symbolic link in its place: the files written there must land in the
/// folder the user named, not where a link points.
pub fn create_own_dir(dir: &Path) -> anyhow::Result<()> {
    if std::fs::symlink_metadata(dir).is_ok_and(|m| m.file_type().is_symlink()) {
        anyhow::bail!(
            "{} is a symbolic link: scara-mc writes its own files there and follows no link to do so; remove the link",
            dir.display()
        );
    }
    create_dir(dir)
}

/// A size as a person reads it: kB (rounded up), MB, GB.
pub fn bytes(b: u64) -> String {
    match b {
        b if b >= 1 << 30 => format!("{:.1} GB", b as f64 / (1u64 << 30) as f64),
        b if b >= 1 << 20 => format!("{:.0} MB", b as f64 / (1u64 << 20) as f64),
        b => format!("{:.0} kB", (b as f64 / 1024.0).ceil()),
    }
}
