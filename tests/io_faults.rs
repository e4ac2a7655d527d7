//! Fault injection: bytes flipped or zeroed in parts, in the growing runs
//! and alarms files and in finished files; truncation; swapped manifest
//! entries; two writers at once; a full disk; a stop in the middle of a
//! long chunk; a study too large for the machine; a corrupt net. Each case
//! ends in the same bytes as an uninterrupted run, or in a refusal that
//! names what failed: never in exit 0 with different numbers.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use scara_mc::engine::{Backend, Engine};
use scara_mc::results::folder::{Manifest, PartKind};
use scara_mc::results::ledger::verify;
use scara_mc::runner::{RunOptions, aggregate_shards, run_study};
use scara_mc::study::Study;

use crate::resume::{cli_run, cli_run_in_chunks, study_file};
use crate::scratch;
use crate::support::{binary, flip, run_options};

/// Every file a one-pass run's result is made of.
const RESULTS: [&str; 8] = [
    "runs.parquet",
    "alarms.parquet",
    "detection.parquet",
    "detection.csv",
    "summary.parquet",
    "summary.csv",
    "warnings.txt",
    "run.json",
];

/// The one-pass mixed study (every fault type, rule and generator, 36
/// cells) with 2 replicates: 72 instances, 6 chunks of 12.
fn one_pass(dir: &Path) -> Study {
    let path = dir.join("study.toml");
    std::fs::write(&path, crate::evaluate::MIXED.replace("replicates = 30", "replicates = 2")).unwrap();
    Study::load(&path).unwrap()
}

fn opts(out: &Path) -> RunOptions {
    run_options(out, 12)
}

/// The files of both folders are the same bytes (run.json aside: it
/// records times).
fn assert_same(a: &Path, b: &Path) {
    for f in RESULTS.iter().filter(|f| **f != "run.json") {
        let (x, y) = (std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap());
        assert!(x == y, "{f} differs between {} and {}", a.display(), b.display());
    }
}

/// None of the result files is in `dir`: nothing was published.
fn assert_unpublished(dir: &Path) {
    for f in RESULTS {
        assert!(!dir.join(f).exists(), "{f} was published in {}", dir.display());
    }
}

fn zero(path: &Path, range: std::ops::Range<u64>) {
    let mut bytes = std::fs::read(path).unwrap();
    bytes[range.start as usize..range.end as usize].fill(0);
    std::fs::write(path, bytes).unwrap();
}

/// The scratch folder and an uninterrupted run of the study in `whole`.
fn with_reference(name: &str) -> (PathBuf, Study, PathBuf) {
    let dir = scratch(name);
    let study = one_pass(&dir);
    let whole = dir.join("whole");
    run_study(&study, &opts(&whole)).unwrap();
    (dir, study, whole)
}

#[test]
fn damaged_parts_in_the_growing_files_are_computed_again() {
    let (dir, study, whole) = with_reference("faults_growing");
    let cut = dir.join("cut");
    run_study(&study, &RunOptions { stop_after: Some(4), ..opts(&cut) }).unwrap_err();
    let m = Manifest::load(&cut).unwrap();
    let (runs, alarms) = (cut.join(m.inline_file.as_ref().unwrap()), cut.join(m.alarms_inline_file.as_ref().unwrap()));
    let entry = |c: u64| m.inline.iter().find(|p| p.chunk == c).unwrap().clone();
    // 4 KB zeroed in chunk 1's runs part, one byte flipped in chunk 2's
    // alarm part and in chunk 3's tally part: each a block a power cut left.
    let one = entry(1);
    zero(&runs, one.offset + one.length / 4..(one.offset + one.length / 4 + 4096).min(one.offset + one.length));
    let two = entry(2).alarms.unwrap();
    flip(&alarms, two.offset + two.length / 2);
    let three = entry(3).tally.unwrap();
    flip(&runs, three.offset + three.length / 3);
    let report = run_study(&study, &RunOptions { resume: true, ..opts(&cut) }).unwrap();
    assert_eq!(report.instances, study.instance_count() - 12, "only chunk 0 is kept");
    assert_same(&whole, &cut);
    verify(&cut).unwrap();
}

#[test]
fn part_checksums_are_xxh3_128_and_older_sha256_ones_are_still_checked() {
    use scara_mc::checksum::{part_checksum, part_checksum_matches};
    // XXH3-128 of no bytes, and SHA-256 of "abc", as their authors publish them.
    assert_eq!(part_checksum(b""), "xxh3-128:99aa06d3014798d86001c324468d497f");
    let abc = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";
    assert!(part_checksum_matches(b"abc", abc) && !part_checksum_matches(b"abd", abc));
    assert!(!part_checksum_matches(b"abd", &part_checksum(b"abc")));

    // Shards whose manifests record SHA-256 part sums (as folders written
    // before XXH3 did) aggregate to the same bytes, and a damaged part is
    // still refused.
    let (dir, study, whole) = with_reference("faults_legacy_sums");
    let shards: Vec<PathBuf> = (1..=2).map(|k| dir.join(format!("shard-{k}"))).collect();
    for (k, s) in shards.iter().enumerate() {
        run_study(&study, &RunOptions { shard: (k as u64 + 1, 2), ..opts(s) }).unwrap();
        let mut m = Manifest::load(s).unwrap();
        for sums in &mut m.sums {
            assert!(sums.runs.starts_with("xxh3-128:"), "{}", sums.runs);
            let sha = |kind: PartKind| scara_mc::checksum::sha256(&std::fs::read(kind.path(s, sums.chunk)).unwrap());
            sums.runs = sha(PartKind::Runs);
            sums.tally = sums.tally.as_ref().map(|_| sha(PartKind::Tally));
            sums.alarms = sums.alarms.as_ref().map(|_| sha(PartKind::Alarms));
        }
        m.save(s).unwrap();
        verify(s).unwrap();
    }
    let merged = dir.join("merged");
    aggregate_shards(&shards, &merged, false, false).unwrap();
    assert_same(&whole, &merged);
    let part = PartKind::Tally.path(&shards[0], 0);
    flip(&part, std::fs::metadata(&part).unwrap().len() / 2);
    let msg = format!("{:#}", aggregate_shards(&shards, &dir.join("again"), false, false).unwrap_err());
    assert!(msg.contains("tally part of chunk 0") && msg.contains("checksum"), "{msg}");
}

#[test]
fn damaged_shard_parts_are_refused_by_aggregate_and_computed_again_by_resume() {
    let (dir, study, whole) = with_reference("faults_shards");
    let shards: Vec<PathBuf> = (1..=2).map(|k| dir.join(format!("shard-{k}"))).collect();
    for (k, s) in shards.iter().enumerate() {
        run_study(&study, &RunOptions { shard: (k as u64 + 1, 2), ..opts(s) }).unwrap();
    }
    // Chunk 1 is shard 2's; one flipped byte in its runs part.
    let part = PartKind::Runs.path(&shards[1], 1);
    flip(&part, std::fs::metadata(&part).unwrap().len() / 2);
    let merged = dir.join("merged");
    let msg = format!("{:#}", aggregate_shards(&shards, &merged, false, false).unwrap_err());
    assert!(msg.contains("runs part of chunk 1") && msg.contains("shard 2/2") && msg.contains("checksum"), "{msg}");
    assert!(msg.contains("--resume"), "the message says how to recover: {msg}");
    assert_unpublished(&merged);
    let msg = format!("{:#}", verify(&shards[1]).unwrap_err());
    assert!(msg.contains("chunk 1") && msg.contains("1 of"), "{msg}");
    // A truncated alarm part of shard 1 (chunk 2), too.
    let part = PartKind::Alarms.path(&shards[0], 2);
    let file = std::fs::OpenOptions::new().write(true).open(&part).unwrap();
    file.set_len(std::fs::metadata(&part).unwrap().len() / 2).unwrap();
    for (k, s) in shards.iter().enumerate() {
        let r = run_study(&study, &RunOptions { shard: (k as u64 + 1, 2), resume: true, ..opts(s) }).unwrap();
        assert_eq!(r.instances, 12, "shard {}: the damaged chunk alone is computed again", k + 1);
    }
    aggregate_shards(&shards, &merged, false, false).unwrap();
    assert_same(&whole, &merged);
}

#[test]
fn manifest_entries_that_point_at_other_parts_are_caught() {
    let (dir, study, whole) = with_reference("faults_swapped");
    // A copy of the finished folder whose manifest swaps chunks 1 and 2,
    // their checksums included: only the parts' own labels tell.
    let swapped = dir.join("swapped");
    std::fs::create_dir_all(&swapped).unwrap();
    for e in std::fs::read_dir(&whole).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_file() {
            std::fs::copy(e.path(), swapped.join(e.file_name())).unwrap();
        }
    }
    let mut m = Manifest::load(&swapped).unwrap();
    let swap = |c: &mut u64| {
        *c = if *c == 1 {
            2
        } else if *c == 2 {
            1
        } else {
            *c
        }
    };
    m.inline.iter_mut().for_each(|p| swap(&mut p.chunk));
    m.sums.iter_mut().for_each(|s| swap(&mut s.chunk));
    m.save(&swapped).unwrap();
    let msg = format!(
        "{:#}",
        aggregate_shards(std::slice::from_ref(&swapped), &dir.join("merged"), false, false).unwrap_err()
    );
    assert!(msg.contains("labelled") && msg.contains("\"chunk\":2") && msg.contains("another part"), "{msg}");
    assert_unpublished(&dir.join("merged"));
    let report = run_study(&study, &RunOptions { resume: true, ..opts(&swapped) }).unwrap();
    assert_eq!(report.instances, 24, "chunks 1 and 2 are computed again");
    assert_same(&whole, &swapped);
}

#[test]
fn verify_names_every_damaged_or_missing_final_file() {
    let (dir, _, whole) = with_reference("faults_verify");
    let checked = verify(&whole).unwrap();
    assert!(checked.len() >= RESULTS.len(), "{checked:?}");
    let copy = dir.join("copy");
    std::fs::create_dir_all(&copy).unwrap();
    for f in RESULTS.iter().chain(&["manifest.json", "study.toml"]) {
        std::fs::copy(whole.join(f), copy.join(f)).unwrap();
    }
    verify(&copy).unwrap();
    flip(&copy.join("summary.csv"), 10);
    std::fs::remove_file(copy.join("detection.csv")).unwrap();
    let st = binary().arg("verify").arg(&copy).output().unwrap();
    let msg = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success(), "{msg}");
    assert!(msg.contains("2 of") && msg.contains("summary.csv") && msg.contains("detection.csv"), "{msg}");
}

/// Starts a slow CLI run (f64, one thread) and waits until it holds its
/// folder; returns the child.
fn start_slow_run(study: &Path, out: &Path, chunk: u64, envs: &[(&str, &str)]) -> std::process::Child {
    let child = cli_run_in_chunks(study, out, chunk).envs(envs.iter().copied()).stderr(Stdio::piped()).spawn().unwrap();
    let start = Instant::now();
    while !out.join("manifest.json").exists() {
        assert!(start.elapsed() < Duration::from_secs(30), "the run did not start");
        std::thread::sleep(Duration::from_millis(10));
    }
    child
}

#[test]
fn a_second_writer_is_refused_naming_the_first() {
    let dir = scratch("faults_two_writers");
    // 960 instances in 30 chunks: several seconds on one thread.
    let study = study_file(&dir, 20);
    let out = dir.join("out");
    let first = start_slow_run(&study, &out, 32, &[]);
    let pid = first.id();
    for extra in [&[][..], &["--force"][..]] {
        let st = cli_run(&study, &out).args(extra).output().unwrap();
        let msg = String::from_utf8_lossy(&st.stderr);
        assert!(!st.status.success() && msg.contains(&format!("in use by scara-mc (PID {pid})")), "{extra:?}: {msg}");
    }
    let st = binary().arg("aggregate").arg(&out).arg("--out").arg(dir.join("merged")).output().unwrap();
    let msg = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success() && msg.contains("in use"), "aggregate of a shard still written: {msg}");
    let done = first.wait_with_output().unwrap();
    assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
    verify(&out).unwrap();
    // The lock went with its process: the folder takes a resume now.
    let st = binary().args(["run", "--quiet", "--backend", "cpu", "--resume", "--out"]).arg(&out).arg(&study).output();
    assert!(st.unwrap().status.success());
}

#[test]
fn a_stop_in_the_middle_of_a_long_chunk_is_bounded_and_resumes() {
    let dir = scratch("faults_bounded_stop");
    let study = study_file(&dir, 12);
    let out = dir.join("out");
    // One chunk of all 576 instances: seconds on one thread.
    let child = start_slow_run(&study, &out, 1000, &[("SCARA_MC_STOP_GRACE_S", "1")]);
    std::thread::sleep(Duration::from_millis(300));
    let signalled = Instant::now();
    // SAFETY: sending a signal to our own child process.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let st = child.wait_with_output().unwrap();
    let waited = signalled.elapsed();
    let msg = String::from_utf8_lossy(&st.stderr);
    assert_eq!(st.status.code(), Some(130), "{msg}");
    assert!(waited < Duration::from_secs(4), "stopped {waited:?} after SIGTERM");
    assert!(msg.contains("dropped") && msg.contains("--resume --backend cpu --precision f64"), "{msg}");
    assert!(Manifest::load(&out).unwrap().done.is_empty(), "the chunk in flight was dropped");
    let mut resume = binary();
    resume.args(["run", "--quiet", "--backend", "cpu", "--precision", "f64", "--resume", "--out"]);
    let st = resume.arg(&out).arg(&study).output().unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    // The same bytes as one uninterrupted run in chunks of the same size.
    let whole = dir.join("whole");
    let opts = RunOptions { chunk: Some(1000), threads: 1, ..RunOptions::new(Backend::Cpu(Engine::CpuF64), &whole) };
    run_study(&Study::load(&study).unwrap(), &opts).unwrap();
    for f in ["runs.parquet", "summary.csv", "summary.parquet"] {
        assert!(std::fs::read(whole.join(f)).unwrap() == std::fs::read(out.join(f)).unwrap(), "{f}");
    }
}

/// A tmpfs of `size` mounted at `dir` (this test binary runs as root in
/// CI); None where it cannot be mounted.
fn small_disk(dir: &Path, size: &str) -> Option<()> {
    std::fs::create_dir_all(dir).unwrap();
    let st = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
        .arg(dir)
        .stderr(Stdio::null())
        .status()
        .ok()?;
    st.success().then_some(())
}

fn remount(dir: &Path, size: &str) {
    let st = std::process::Command::new("mount").args(["-o", &format!("remount,size={size}")]).arg(dir).status();
    assert!(st.unwrap().success());
}

struct Unmount(PathBuf);

impl Drop for Unmount {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_stops_with_a_message_publishes_nothing_and_resume_finishes() {
    let (dir, study, whole) = with_reference("faults_full_disk");
    let disk = dir.join("disk");
    if small_disk(&disk, "64k").is_none() {
        eprintln!("SKIP: cannot mount a tmpfs here (not root?)");
        return;
    }
    let _unmount = Unmount(disk.clone());
    let out = disk.join("out");
    // A fresh run: the disk fills while its parts are written.
    let msg = format!("{:#}", run_study(&study, &opts(&out)).unwrap_err());
    eprintln!("a fresh run on a full disk: {msg}");
    assert!(msg.contains("is full") && msg.contains(&disk.display().to_string()), "{msg}");
    assert!(msg.contains("--resume"), "{msg}");
    assert_unpublished(&out);
    // All chunks but the last done, as parts of their own (a resume
    // stopped before it), then room for the last part and half as much
    // again: the final files cannot be written beside the parts. The
    // resume computes the last chunk, fails in its final phase, publishes
    // nothing and keeps the parts (the last one's record may not fit on the
    // full disk beside the final files: then it is computed again).
    remount(&disk, "64m");
    let left = 6 - Manifest::load(&out).unwrap().done.len();
    let stopped = run_study(&study, &RunOptions { resume: true, stop_after: Some(left - 1), ..opts(&out) });
    assert!(stopped.unwrap_err().is::<scara_mc::runner::Interrupted>());
    let parts: u64 = std::fs::read_dir(out.join("parts")).unwrap().map(|e| e.unwrap().metadata().unwrap().len()).sum();
    let used = (64 << 20) - scara_mc::io::free_disk(&disk).unwrap();
    remount(&disk, &(used + parts / 2).to_string());
    let msg = format!("{:#}", run_study(&study, &RunOptions { resume: true, ..opts(&out) }).unwrap_err());
    eprintln!("a resume whose final files do not fit: {msg}");
    assert!(msg.contains("is full"), "{msg}");
    assert_unpublished(&out);
    assert!(Manifest::load(&out).unwrap().done.len() >= 5, "the parts are kept");
    verify(&out).unwrap();
    remount(&disk, "64m");
    let report = run_study(&study, &RunOptions { resume: true, ..opts(&out) }).unwrap();
    assert!(report.instances <= 12, "at most the last chunk is computed again");
    assert_same(&whole, &out);
    verify(&out).unwrap();
}

#[test]
fn a_study_beyond_this_machine_is_refused_before_its_first_chunk() {
    let dir = scratch("faults_estimate");
    let path = dir.join("huge.toml");
    // One cell of 4 × 10^9 runs, each with 300 alarm rows: terabytes of
    // alarms.parquet whatever the encoding gains.
    std::fs::write(
        &path,
        "[study]\nseed = 1\nreplicates = 4000000000\nepisode = 1.0\n[residual]\nweights = \"builtin:increment\"\n[controller]\nswitching = \"never\"\n[evaluate]\nh = { from = 1, to = 10, step = 1 }\nlambda = { from = 1, to = 30, step = 1 }\n",
    )
    .unwrap();
    let study = Study::load(&path).unwrap();
    let out = dir.join("out");
    let run = RunOptions { estimate: true, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), &out) };
    let start = Instant::now();
    let msg = format!("{:#}", run_study(&study, &run).unwrap_err());
    assert!(msg.contains("free on the disk") && msg.contains("--yes"), "{msg}");
    assert!(start.elapsed() < Duration::from_secs(20), "refused only after {:?}", start.elapsed());
    assert!(!out.join("manifest.json").exists(), "nothing started");
    // The folder counts as empty for the next try.
    std::fs::write(
        &path,
        "[study]\nseed = 1\nreplicates = 3\nepisode = 1.0\n[residual]\nweights = \"builtin:increment\"\n",
    )
    .unwrap();
    run_study(&Study::load(&path).unwrap(), &run).unwrap();
}

#[test]
fn a_net_whose_residuals_cannot_be_finite_is_refused() {
    let dir = scratch("faults_net");
    let mut net: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(crate::repo().join("weights/paper_increment.json")).unwrap())
            .unwrap();
    net["net"]["b2"][0] = serde_json::json!(1e300);
    std::fs::write(dir.join("bad.json"), serde_json::to_string(&net).unwrap()).unwrap();
    std::fs::write(dir.join("study.toml"), "[study]\nseed = 1\nreplicates = 2\n[residual]\nweights = \"bad.json\"\n")
        .unwrap();
    let msg = Study::load(&dir.join("study.toml")).unwrap_err().to_string();
    assert!(msg.contains("bad.json") && msg.contains("would not be finite"), "{msg}");
}

#[test]
fn io_errors_name_the_path_and_the_next_step() {
    let dir = scratch("faults_messages");
    let study = study_file(&dir, 1);
    std::fs::write(dir.join("a-file"), "").unwrap();
    let st = cli_run(&study, &dir.join("a-file/out")).output().unwrap();
    let msg = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success() && msg.contains("a-file") && msg.contains("is a file, not a folder"), "{msg}");
    // More than 40 cells: the printed summary stops at 40 and says where the rest is.
    let cells = Study::load(&study).unwrap().cells.len();
    assert!(cells > 40);
    let out = dir.join("out");
    let loud = binary()
        .args(["run", "--precision", "f64", "--backend", "cpu", "--chunk", "64", "--out"])
        .arg(&out)
        .arg(&study)
        .output();
    let st = loud.unwrap();
    let printed = String::from_utf8_lossy(&st.stdout);
    let more = format!("… {} more cells (of {cells})", cells - 40);
    assert!(st.status.success() && printed.contains(&more), "{printed}");
    // A different --chunk on resume is said to be unused.
    let st = cli_run_in_chunks(&study, &out, 5).arg("--resume").output().unwrap();
    let msg = String::from_utf8_lossy(&st.stderr);
    assert!(st.status.success() && msg.contains("--chunk 5 is not used") && msg.contains("chunks of 64"), "{msg}");
}

/// `scara-mc run` of `study` into `dir/out` under an address-space limit
/// of 4 GB and `limit` seconds of CPU: (exit, output, seconds taken).
fn run_limited(
    dir: &Path,
    study: &str,
    extra_limit: Option<(libc::__rlimit_resource_t, u64)>,
) -> (Option<i32>, String, f64) {
    use std::os::unix::process::CommandExt;
    let path = dir.join("study.toml");
    std::fs::write(&path, study).unwrap();
    let mut c = binary();
    c.args(["run", "--quiet", "--backend", "cpu", "--threads", "1", "--out"]).arg(dir.join("out")).arg(&path);
    // SAFETY: setrlimit is async-signal-safe; the child only then execs.
    unsafe {
        c.pre_exec(move || {
            let set = |what, n: u64| libc::setrlimit(what, &libc::rlimit { rlim_cur: n, rlim_max: n });
            set(libc::RLIMIT_AS, 4 << 30);
            set(libc::RLIMIT_CPU, 60);
            if let Some((what, n)) = extra_limit {
                set(what, n);
            }
            Ok(())
        });
    }
    let start = Instant::now();
    let out = c.output().unwrap();
    let msg = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.code(), msg, start.elapsed().as_secs_f64())
}

#[test]
fn grids_and_inputs_that_would_exhaust_the_machine_are_refused_within_seconds() {
    let dir = scratch("faults_exhausting");
    let small = crate::ledger::SMALL;
    // 10^7 settings: 1,000 h × 10^4 λ.
    let grid = small
        .replace("h = [1, 3]", "h = { from = 1, to = 1000, step = 1 }")
        .replace("lambda = [3.0, 6.0, 12.0]", "lambda = { from = 1, to = 10000, step = 1 }");
    let (code, msg, s) = run_limited(&dir, &grid, None);
    assert!(code == Some(1) && msg.contains("10000000 settings") && s < 10.0, "{code:?} after {s} s: {msg}");
    // 10^5 settings in each of 11 cells: over the (cell, setting) bound.
    let rows = small
        .replace("h = [1, 3]", "h = { from = 1, to = 10, step = 1 }")
        .replace("lambda = [3.0, 6.0, 12.0]", "lambda = { from = 1, to = 10000, step = 1 }")
        .replace("[evaluate]", "[sweep]\nnoise.sigma = [1e-6, 2e-6, 3e-6, 4e-6, 5e-6, 6e-6]\n[evaluate]");
    let (code, msg, s) = run_limited(&dir, &rows, None);
    assert!(code == Some(1) && msg.contains("(cell, setting) rows") && s < 10.0, "{code:?} after {s} s: {msg}");
    // Weights that are not a regular file, however large or slow.
    let fifo = dir.join("weights.fifo");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: a FIFO made in our own scratch folder.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    for weights in ["/dev/urandom", "/dev/zero", fifo.to_str().unwrap()] {
        let study = small.replace("[controller]", &format!("[residual]\nweights = {weights:?}\n[controller]"));
        let (code, msg, s) = run_limited(&dir, &study, None);
        assert!(
            code == Some(1) && msg.contains("not a regular file") && s < 10.0,
            "{weights}: {code:?} after {s} s: {msg}"
        );
    }
}

#[test]
fn a_file_size_limit_stops_the_run_with_a_message_not_a_signal() {
    let dir = scratch("faults_fsize");
    let (code, msg, _) = run_limited(&dir, crate::ledger::SMALL, Some((libc::RLIMIT_FSIZE, 8 << 10)));
    assert_eq!(code, Some(1), "{msg}");
    assert!(msg.contains("ulimit -f"), "{msg}");
}

#[test]
fn out_naming_a_file_and_unprintable_case_names_are_refused_with_a_hint() {
    let dir = scratch("faults_small_refusals");
    let study = dir.join("small.toml");
    std::fs::write(&study, crate::ledger::SMALL).unwrap();
    let file = dir.join("a_file");
    std::fs::write(&file, "mine").unwrap();
    let st = cli_run(&study, &file).output().unwrap();
    let msg = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success() && msg.contains("is a file, not a folder"), "{msg}");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "mine");
    // 200,000 instances in chunks of 1: more chunks than a run may have.
    let many = dir.join("many.toml");
    std::fs::write(&many, crate::ledger::SMALL.replace("replicates = 8", "replicates = 100000")).unwrap();
    let st = cli_run_in_chunks(&many, &dir.join("many_out"), 1).output().unwrap();
    let msg = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success() && msg.contains("200000 chunks") && msg.contains("--chunk 2 or more"), "{msg}");
    // Names as written in TOML (escapes included).
    for (name, why) in [("", "is empty"), ("  ", "is empty"), ("a\\u001B[31mred", "U+001B"), ("nul\\u0000", "U+0000")] {
        let text = crate::ledger::SMALL.replace("name = \"bias\"", &format!("name = \"{name}\""));
        let e = Study::from_text(&text, "s.toml", &dir, "s").unwrap_err().to_string();
        assert!(e.contains(why) && !e.contains('\u{1b}'), "{name:?}: {e}");
    }
}

#[test]
fn many_cases_load_in_linear_time() {
    let case = |i: usize| {
        format!("[[case]]\nname = \"c{i}\"\nfault.type = \"bias\"\nfault.magnitude = {}\n", 1e-3 + i as f64 * 1e-9)
    };
    let load = |n: usize| {
        let text =
            format!("[study]\nseed = 1\nreplicates = 1\nepisode = 1.0\n{}", (0..n).map(case).collect::<String>());
        let start = Instant::now();
        let study = Study::from_text(&text, "many.toml", &crate::repo().join("studies"), "many").unwrap();
        assert_eq!(study.cells.len(), n);
        start.elapsed().as_secs_f64()
    };
    let (small, large) = (load(25_000), load(200_000));
    // Linear: 8× the cases in well under 64× the time (quadratic), and the
    // 200,000 within 5 s.
    assert!(large < 5.0 && large < 20.0 * small.max(0.05), "25,000 cases {small:.2} s, 200,000 {large:.2} s");
}

/// Runs `cmd` and returns whether it succeeded and its peak resident
/// memory in bytes (wait4's ru_maxrss; wait4 reaps the child).
#[allow(clippy::zombie_processes)]
fn peak_memory(cmd: &mut std::process::Command) -> (bool, u64) {
    let child = cmd.stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let (mut status, mut usage) = (0, unsafe { std::mem::zeroed::<libc::rusage>() });
    // SAFETY: waiting for our own child, into locals.
    let pid = unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut usage) };
    assert_eq!(pid, child.id() as i32);
    (libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0, usage.ru_maxrss as u64 * 1024)
}

/// The estimate printed before a run (and kept in run.json) is within half
/// again of the run's wall time, its final files' bytes and its peak
/// memory, for chunks of 1 (2,000 chunks, each with its footers), 64 and
/// the default (16,000 instances, runs of seconds). Bytes and memory hold
/// in every run; the time in the median of three runs' ratios, since the
/// same run on a shared 2-core machine scatters by up to 1.8x from one
/// start to the next (its probe and its run see different moments), and
/// a single run tests that scatter, not the estimate.
#[test]
fn the_estimate_holds_within_half_again_of_what_the_run_takes() {
    let dir = scratch("faults_estimate_holds");
    let within = |ratio: f64| (1.0 / 1.5..=1.5).contains(&ratio);
    for (chunk, replicates) in [("1", 1000), ("64", 8000), ("default", 8000)] {
        let path = dir.join(format!("study_{chunk}.toml"));
        std::fs::write(&path, crate::ledger::SMALL.replace("replicates = 8", &format!("replicates = {replicates}")))
            .unwrap();
        let mut time_ratios = Vec::new();
        for attempt in 0..3 {
            let out = dir.join(format!("out_{chunk}_{attempt}"));
            let mut c = binary();
            c.args(["run", "--quiet", "--backend", "cpu", "--precision", "f32", "--threads", "1", "--out"])
                .arg(&out)
                .arg(&path);
            if chunk != "default" {
                c.args(["--chunk", chunk]);
            }
            let (ok, memory) = peak_memory(&mut c);
            assert!(ok, "--chunk {chunk}");
            let meta: serde_json::Value =
                serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
            let files: u64 =
                meta["files"].as_object().unwrap().keys().map(|f| std::fs::metadata(out.join(f)).unwrap().len()).sum();
            let e = &meta["estimate"];
            for (what, estimated, measured) in [
                ("output bytes", e["output_bytes"].as_f64().unwrap(), files as f64),
                ("peak memory", e["memory_bytes"].as_f64().unwrap(), memory as f64),
            ] {
                assert!(
                    within(estimated / measured),
                    "--chunk {chunk}: {what} estimated {estimated:.3e}, measured {measured:.3e}"
                );
            }
            let (estimated, measured) = (e["seconds"].as_f64().unwrap(), meta["wall_seconds"].as_f64().unwrap());
            time_ratios.push(estimated / measured);
            std::fs::remove_dir_all(&out).unwrap();
        }
        time_ratios.sort_by(f64::total_cmp);
        assert!(
            within(time_ratios[1]),
            "--chunk {chunk}: seconds estimated / measured in three runs {time_ratios:.2?}"
        );
    }
}
