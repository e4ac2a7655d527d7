//! The checksums a folder keeps, each in the form its record names:
//!
//! - a published file's (the ledger in manifest.json, run.json's `files`):
//!   `blake3:` and the BLAKE3 of its bytes; a bare SHA-256 for the study's
//!   copy (the SHA-256 of the study that ran, `study_sha256`) and, in
//!   folders written before BLAKE3, for every file. Both are cryptographic,
//!   so a ledger whose own hash a user keeps vouches for every file it
//!   lists;
//! - a run part's (manifest.json's `sums`): `xxh3-128:` and the XXH3-128 of
//!   its bytes, or in older folders a bare SHA-256; it catches damage, not a
//!   deliberate edit (the part's bytes reach a final file the ledger covers);
//! - the study's and the nets' identity (`study_sha256`, `weights_sha256`):
//!   SHA-256, which `sha256sum study.toml` reproduces.
//!
//! BLAKE3 for the published files because runs.parquet is hundreds of MB
//! hashed while the simulation runs beside it: 0.10 s a 343 MB file on one
//! core of a 2-core AMD EPYC (AVX2), against 0.22 s for SHA-256 with the
//! processor's SHA instructions and 1.3–1.7 s without them
//! (docs/PERFORMANCE.md, "Published files' checksums in BLAKE3").

use std::io::Write;

use sha2::{Digest, Sha256};

/// The SHA-256 of `bytes`, as lower-case hex.
pub fn sha256(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

pub fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// A run part's checksum, as the manifest records it: `xxh3-128:` and the
/// XXH3-128 of `bytes` in hex. It catches a part damaged on disk at a tenth
/// of SHA-256's cost (each part is hashed again as bytes of the final file,
/// whose checksum the ledger keeps); it does not vouch against a deliberate
/// edit, which could rewrite the manifest as well.
pub fn part_checksum(bytes: &[u8]) -> String {
    format!("{PART_CHECKSUM}{:032x}", xxhash_rust::xxh3::xxh3_128(bytes))
}

const PART_CHECKSUM: &str = "xxh3-128:";

/// Whether `bytes` match a part checksum the manifest recorded: one of
/// [`part_checksum`]'s, or a bare SHA-256 (what folders written before
/// XXH3 part checksums record).
pub fn part_checksum_matches(bytes: &[u8], recorded: &str) -> bool {
    match recorded.starts_with(PART_CHECKSUM) {
        true => part_checksum(bytes) == recorded,
        false => sha256(bytes) == recorded,
    }
}

/// A published file's checksum, as the ledger and run.json record it:
/// `blake3:` and the BLAKE3 of `bytes` in hex.
pub fn file_checksum(bytes: &[u8]) -> String {
    FileHasher::new(FileHash::Blake3).chain(bytes).finish()
}

const FILE_CHECKSUM: &str = "blake3:";

/// How a published file's recorded checksum was taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileHash {
    /// [`file_checksum`]'s: `blake3:` and 64 hex digits.
    Blake3,
    /// A bare SHA-256, 64 hex digits: the study's copy, and every file in
    /// folders written before BLAKE3.
    Sha256,
}

impl FileHash {
    /// The hash a recorded checksum was taken with, read off its form;
    /// None for a form neither takes (a damaged or later manifest).
    pub fn of(recorded: &str) -> Option<FileHash> {
        let hex64 = |h: &str| h.len() == 64 && h.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
        match recorded.strip_prefix(FILE_CHECKSUM) {
            Some(h) => hex64(h).then_some(FileHash::Blake3),
            None => hex64(recorded).then_some(FileHash::Sha256),
        }
    }
}

/// A published file's checksum as its bytes pass, in the form of `hash`.
pub enum FileHasher {
    Blake3(Box<blake3::Hasher>),
    Sha256(Sha256),
}

impl FileHasher {
    pub fn new(hash: FileHash) -> FileHasher {
        match hash {
            FileHash::Blake3 => FileHasher::Blake3(Box::default()),
            FileHash::Sha256 => FileHasher::Sha256(Sha256::new()),
        }
    }

    pub fn update(&mut self, bytes: &[u8]) {
        match self {
            FileHasher::Blake3(h) => {
                h.update(bytes);
            }
            FileHasher::Sha256(h) => h.update(bytes),
        }
    }

    fn chain(mut self, bytes: &[u8]) -> FileHasher {
        self.update(bytes);
        self
    }

    /// The checksum as it is recorded.
    pub fn finish(self) -> String {
        match self {
            FileHasher::Blake3(h) => format!("{FILE_CHECKSUM}{}", h.finalize().to_hex()),
            FileHasher::Sha256(h) => hex(&h.finalize()),
        }
    }
}

/// A writer that takes a published file's checksum of what passes through
/// it, instead of reading the file back.
pub struct Hashed<W> {
    pub inner: W,
    hash: FileHasher,
    /// Seconds spent writing and hashing (run.json's `publish_seconds`).
    pub write_seconds: f64,
    pub hash_seconds: f64,
}

impl<W: Write> Hashed<W> {
    pub fn new(inner: W) -> Hashed<W> {
        Hashed { inner, hash: FileHasher::new(FileHash::Blake3), write_seconds: 0.0, hash_seconds: 0.0 }
    }

    /// The writer and the [`file_checksum`] of everything written to it.
    pub fn finish(self) -> (W, String) {
        (self.inner, self.hash.finish())
    }
}

impl<W: Write> Write for Hashed<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let t = std::time::Instant::now();
        let n = self.inner.write(buf)?;
        let written = t.elapsed().as_secs_f64();
        self.hash.update(&buf[..n]);
        self.write_seconds += written;
        self.hash_seconds += t.elapsed().as_secs_f64() - written;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// BLAKE3 and SHA-256 of "" and "abc", as their authors publish them.
    #[test]
    fn file_checksums_are_blake3_and_bare_ones_sha256() {
        let empty = "blake3:af1349b9f5f9a1a6a0404dea36dcc9499bcb25c9adc112b7cc9a93cae41f3262";
        assert_eq!(file_checksum(b""), empty);
        assert_eq!(file_checksum(b"abc"), "blake3:6437b3ac38465133ffb63b75273a8db548c558465d79db03fd359c6cd5bd9d85");
        let abc = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";
        assert_eq!((FileHash::of(empty), FileHash::of(abc)), (Some(FileHash::Blake3), Some(FileHash::Sha256)));
        for unknown in ["", "blake3:", &abc[1..], &abc.to_uppercase(), &format!("sha512:{abc}"), &empty[..70]] {
            assert_eq!(FileHash::of(unknown), None, "{unknown}");
        }
        assert_eq!(FileHasher::new(FileHash::Sha256).chain(b"ab").chain(b"c").finish(), abc);
    }

    /// A file read in pieces, and one written through [`Hashed`] in
    /// pieces, give the checksum of its bytes taken whole: across BLAKE3's
    /// 1 KiB chunks and this reader's 1 MiB buffer.
    #[test]
    fn a_file_hashed_in_pieces_is_hashed_as_its_bytes() {
        let bytes: Vec<u8> = (0..(3 << 20) + 1234u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
        let path = std::env::temp_dir().join(format!("scara-mc-checksum-{}", std::process::id()));
        let mut w = Hashed::new(std::fs::File::create(&path).unwrap());
        for piece in bytes.chunks(777_777) {
            w.write_all(piece).unwrap();
        }
        let (_, written) = w.finish();
        assert_eq!(written, file_checksum(&bytes));
        assert_eq!(crate::io::checksum_file(&path, FileHash::Blake3).unwrap(), written);
        assert_eq!(crate::io::checksum_file(&path, FileHash::Sha256).unwrap(), sha256(&bytes));
        std::fs::remove_file(&path).unwrap();
    }
}
