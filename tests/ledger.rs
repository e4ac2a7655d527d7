//! What a folder vouches for and what in it is the tool's: the study read
//! once and never touched, the manifest's ledger of published files
//! (run.json included), the readers that check it first, a lock that does
//! not follow symlinks, shards whose study copy was edited.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use scara_mc::results::ledger::{Check, verify_folder};
use scara_mc::results::{calibrate, report};

use crate::scratch;
use crate::support::{binary, flip};

/// A small one-pass study: 2 cells × 8 replicates, 3 s episodes, the
/// threshold rule evaluated at 2 h × 3 λ; seconds on one thread.
pub(crate) const SMALL: &str = r#"
[study]
name = "small"
seed = 5
replicates = 8
episode = 3.0
[noise]
sigma = 1e-6
[controller]
switching = "never"
[fault]
onset = 1.5
[[case]]
name = "fault-free"
fault.type = "none"
[[case]]
name = "bias"
fault.type = "bias"
fault.magnitude = 0.01
[evaluate]
h = [1, 3]
lambda = [3.0, 6.0, 12.0]
targets = { fa_per_hour = [1000] }
"#;

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// `scara-mc run STUDY --out OUT` on the f32 engine, one thread, chunks of 4.
fn run(study: &Path, out: &Path) -> Command {
    let mut c = binary();
    c.args(["run", "--quiet", "--backend", "cpu", "--precision", "f32", "--threads", "1", "--chunk", "4", "--out"])
        .arg(out)
        .arg(study);
    c
}

/// The small study written to `dir/small.toml` and run into `dir/out`.
fn finished(name: &str) -> (PathBuf, PathBuf, PathBuf) {
    let dir = scratch(name);
    let study = dir.join("small.toml");
    std::fs::write(&study, SMALL).unwrap();
    let out = dir.join("out");
    let st = run(&study, &out).output().unwrap();
    assert!(st.status.success(), "{}", text(&st));
    (dir, study, out)
}

fn copy_folder(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_file() {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

fn verify_cli(dir: &Path) -> Output {
    binary().arg("verify").arg(dir).output().unwrap()
}

#[test]
fn verify_covers_run_json_calibration_and_every_published_file() {
    let (dir, _, out) = finished("ledger_verify");
    assert!(out.join("calibration.csv").exists(), "run writes the calibration of its targets");
    let st = verify_cli(&out);
    assert!(st.status.success(), "{}", text(&st));
    assert!(text(&st).contains("ok       calibration.csv") && text(&st).contains("ok       run.json"), "{}", text(&st));

    let fails_after = |name: &str, edit: &dyn Fn(&Path), expect: &str| {
        let copy = dir.join(name);
        copy_folder(&out, &copy);
        edit(&copy);
        let st = verify_cli(&copy);
        assert!(!st.status.success() && text(&st).contains(expect), "{name}: {}", text(&st));
    };
    fails_after("without_run_json", &|d| std::fs::remove_file(d.join("run.json")).unwrap(), "run.json");
    fails_after("emptied", &|d| rewrite_json(&d.join("run.json"), "files"), "run.json");
    let edit_calibration = |d: &Path| {
        let csv = std::fs::read_to_string(d.join("calibration.csv")).unwrap();
        std::fs::write(d.join("calibration.csv"), csv.replacen(",3.0,", ",6.0,", 1) + "\n").unwrap();
    };
    fails_after("edited_calibration", &edit_calibration, "calibration.csv");
    // A ledger emptied by hand (the manifest rewritten) fails too.
    fails_after("unlisted", &|d| rewrite_json(&d.join("manifest.json"), "published"), "lists no published file");
}

/// The ledger records each file's BLAKE3 (the study's copy: the SHA-256 of
/// the study that ran, as the manifest names it), and a folder written
/// before BLAKE3 (each entry a bare SHA-256 under `sha256`, run.json's list
/// likewise) still verifies and is still held to its bytes.
#[test]
fn ledger_checksums_are_blake3_and_older_sha256_ledgers_still_hold() {
    let (dir, _, out) = finished("ledger_blake3");
    let json = |path: &Path| serde_json::from_slice::<serde_json::Value>(&std::fs::read(path).unwrap()).unwrap();
    let blake3 = |path: &Path| format!("blake3:{}", blake3::hash(&std::fs::read(path).unwrap()).to_hex());
    let sha256 = |path: &Path| scara_mc::checksum::sha256(&std::fs::read(path).unwrap());
    let manifest = json(&out.join("manifest.json"));
    let published = manifest["published"].as_object().unwrap();
    assert!(published.len() >= 7, "{published:?}");
    let expected = |name: &str| match name {
        "study.toml" => sha256(&out.join(name)),
        _ => blake3(&out.join(name)),
    };
    assert_eq!(manifest["study_sha256"].as_str(), Some(sha256(&out.join("study.toml")).as_str()));
    for (name, record) in published {
        assert_eq!(record["checksum"].as_str().unwrap(), expected(name), "{name}");
    }
    for (name, listed) in json(&out.join("run.json"))["files"].as_object().unwrap() {
        assert_eq!(listed.as_str().unwrap(), expected(name), "run.json's {name}");
    }

    // The same folder as an older version wrote it.
    let old = dir.join("old");
    copy_folder(&out, &old);
    copy_folder(&out.join("answers"), &old.join("answers"));
    let mut run_json = json(&old.join("run.json"));
    for (name, listed) in run_json["files"].as_object_mut().unwrap() {
        *listed = sha256(&old.join(name)).into();
    }
    std::fs::write(old.join("run.json"), serde_json::to_vec_pretty(&run_json).unwrap()).unwrap();
    let mut manifest = json(&old.join("manifest.json"));
    for (name, record) in manifest["published"].as_object_mut().unwrap() {
        *record = serde_json::json!({ "sha256": sha256(&old.join(name)), "by": record["by"] });
    }
    std::fs::write(old.join("manifest.json"), serde_json::to_vec_pretty(&manifest).unwrap()).unwrap();
    let st = verify_cli(&old);
    assert!(st.status.success() && text(&st).contains("ok       run.json"), "{}", text(&st));
    let st = binary().arg("report").arg(&old).output().unwrap();
    assert!(st.status.success(), "{}", text(&st));
    // The report's own entry joins them in BLAKE3; the manifest saved again
    // keeps the older entries' SHA-256s, under the new field name.
    let st = verify_cli(&old);
    assert!(st.status.success() && text(&st).contains("ok       report.html"), "{}", text(&st));
    for (name, record) in json(&old.join("manifest.json"))["published"].as_object().unwrap() {
        let want = if name == "report.html" { blake3(&old.join(name)) } else { sha256(&old.join(name)) };
        assert_eq!(record["checksum"].as_str(), Some(want.as_str()), "{name}");
        assert!(record.get("sha256").is_none(), "{name}");
    }
    // Its SHA-256s still hold it to its bytes.
    flip(&old.join("summary.parquet"), 100);
    let st = verify_cli(&old);
    assert!(!st.status.success() && text(&st).contains("summary.parquet"), "{}", text(&st));
    let st = binary().arg("report").arg(&old).output().unwrap();
    assert!(!st.status.success() && text(&st).contains("summary.parquet"), "{}", text(&st));
    // A checksum in a form this version does not know is named as such.
    let mut manifest = json(&out.join("manifest.json"));
    manifest["published"]["summary.csv"]["checksum"] = "sha512:00".into();
    std::fs::write(out.join("manifest.json"), serde_json::to_vec_pretty(&manifest).unwrap()).unwrap();
    let st = verify_cli(&out);
    assert!(
        !st.status.success() && text(&st).contains("summary.csv: the manifest records its checksum in a form"),
        "{}",
        text(&st)
    );
}

/// Empties the object `key` of the JSON file `path`.
fn rewrite_json(path: &Path, key: &str) {
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    v[key] = serde_json::json!({});
    std::fs::write(path, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

#[test]
fn an_unfinished_folder_says_so_and_fails_verify() {
    let dir = scratch("ledger_unfinished");
    let study = dir.join("small.toml");
    std::fs::write(&study, SMALL).unwrap();
    let out = dir.join("out");
    let s = scara_mc::study::Study::load(&study).unwrap();
    let opts = scara_mc::runner::RunOptions {
        chunk: Some(4),
        threads: 1,
        stop_after: Some(1),
        ..scara_mc::runner::RunOptions::new(scara_mc::engine::Backend::Cpu(scara_mc::engine::Engine::CpuF32), &out)
    };
    assert!(scara_mc::runner::run_study(&s, &opts).is_err());
    let st = verify_cli(&out);
    assert!(!st.status.success() && text(&st).contains("unfinished: 1 of 4 chunks"), "{}", text(&st));
}

#[test]
fn readers_refuse_a_rewritten_or_damaged_input_naming_it() {
    let (dir, _, out) = finished("ledger_readers");
    // detection.parquet replaced by a valid Parquet file of other counts:
    // the bias cell's as the fault-free one's.
    let other = dir.join("other");
    copy_folder(&out, &other);
    let det = scara_mc::results::table::read_parquet(&other.join("detection.parquet")).unwrap();
    let mut swapped = det.reverse();
    scara_mc::results::table::write_parquet(&mut swapped, &other.join("detection.parquet")).unwrap();
    let targets = [calibrate::Target::PerHour(1000.0)];
    let e = calibrate::calibrate(&other, &targets, 0.95).unwrap_err();
    assert!(format!("{e:#}").contains("detection.parquet") && format!("{e:#}").contains("--no-verify"), "{e:#}");
    let st = binary().arg("report").arg(&other).output().unwrap();
    assert!(!st.status.success() && text(&st).contains("detection.parquet"), "{}", text(&st));
    // With --no-verify it reads, and what it writes is marked unverified.
    calibrate::calibrate_with(&other, &targets, 0.95, Check::Trust, "calibrate").unwrap();
    let st = verify_cli(&other);
    assert!(!st.status.success() && text(&st).contains("--no-verify"), "{}", text(&st));
    // What --no-verify wrote is refused by the next reader too.
    let tainted = dir.join("tainted");
    copy_folder(&out, &tainted);
    calibrate::calibrate_with(&tainted, &targets, 0.95, Check::Trust, "calibrate").unwrap();
    let st = binary().arg("report").arg(&tainted).output().unwrap();
    assert!(!st.status.success() && text(&st).contains("calibration.csv"), "{}", text(&st));

    // Every flipped byte of summary.parquet and detection.parquet is refused
    // before it is parsed.
    for name in ["summary.parquet", "detection.parquet"] {
        let damaged = dir.join(format!("damaged_{name}"));
        copy_folder(&out, &damaged);
        let path = damaged.join(name);
        let len = std::fs::metadata(&path).unwrap().len() as usize;
        for at in 0..len {
            flip(&path, at as u64);
            let e = scara_mc::results::ledger::Inputs::check(&damaged, &[name], Check::Verify).err();
            assert!(e.is_some_and(|e| e.to_string().contains(name)), "{name}: byte {at} not caught");
            flip(&path, at as u64);
        }
    }
}

#[test]
fn a_damaged_file_read_without_verify_ends_in_an_error_not_a_panic() {
    let (dir, _, out) = finished("ledger_no_panic");
    for name in ["summary.parquet", "detection.parquet"] {
        let damaged = dir.join(format!("damaged_{name}"));
        copy_folder(&out, &damaged);
        let path = damaged.join(name);
        let len = std::fs::metadata(&path).unwrap().len() as usize;
        // Every byte of the footer (where a flip moves offsets and lengths),
        // and a spread of the rest.
        let offsets: Vec<usize> = (0..len).filter(|&i| i + 600 >= len || i % 97 == 0).collect();
        for at in offsets {
            flip(&path, at as u64);
            for cmd in ["report", "calibrate"] {
                let mut c = binary();
                c.arg(cmd).arg(&damaged).arg("--no-verify");
                if cmd == "calibrate" {
                    c.arg("--target-fa-per-hour").arg("1000");
                }
                let st = c.output().unwrap();
                assert_ne!(st.status.code(), Some(101), "{cmd} panicked on {name} byte {at}: {}", text(&st));
                assert!(st.status.code().is_some(), "{cmd} was killed on {name} byte {at}");
            }
            flip(&path, at as u64);
        }
    }
}

#[test]
fn a_users_study_in_the_out_folder_is_never_touched() {
    let dir = scratch("ledger_user_study");
    let study = dir.join("small.toml");
    std::fs::write(&study, SMALL).unwrap();
    let exp = dir.join("exp");
    std::fs::create_dir_all(&exp).unwrap();
    let theirs = "# another study of mine\n[study]\nseed = 1\n";
    std::fs::write(exp.join("study.toml"), theirs).unwrap();
    for extra in [&[][..], &["--force"][..]] {
        let st = run(&study, &exp).args(extra).output().unwrap();
        assert!(!st.status.success() && text(&st).contains("study.toml"), "{extra:?}: {}", text(&st));
        assert_eq!(std::fs::read_to_string(exp.join("study.toml")).unwrap(), theirs, "{extra:?}");
    }
    // A file named `parts` is the user's too.
    let parts = dir.join("parts_file");
    std::fs::create_dir_all(&parts).unwrap();
    std::fs::write(parts.join("parts"), "mine").unwrap();
    let st = run(&study, &parts).output().unwrap();
    assert!(!st.status.success() && text(&st).contains("parts"), "{}", text(&st));
    assert_eq!(std::fs::read_to_string(parts.join("parts")).unwrap(), "mine");
}

#[test]
fn the_natural_layout_keeps_its_study_through_an_interrupt_and_resumes() {
    let dir = scratch("ledger_natural");
    let exp = dir.join("exp");
    std::fs::create_dir_all(&exp).unwrap();
    let study = exp.join("study.toml");
    // 96 instances in chunks of 4 on one f64 thread: long enough to interrupt.
    let body = SMALL.replace("replicates = 8", "replicates = 48");
    std::fs::write(&study, &body).unwrap();
    let mut c = binary();
    c.args(["run", "--quiet", "--backend", "cpu", "--precision", "f64", "--threads", "1", "--chunk", "4", "--out"])
        .arg(&exp)
        .arg(&study)
        .stderr(std::process::Stdio::piped());
    let child = c.spawn().unwrap();
    let start = std::time::Instant::now();
    while !exp.join("manifest.json").exists() {
        assert!(start.elapsed().as_secs() < 30, "the run did not start");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let st = child.wait_with_output().unwrap();
    assert_eq!(std::fs::read_to_string(&study).unwrap(), body, "the study file is the user's");
    if st.status.code() == Some(130) {
        let msg = String::from_utf8_lossy(&st.stderr);
        let resume = msg.lines().find_map(|l| l.split("Resume with: ").nth(1)).unwrap();
        let args: Vec<&str> = resume.split_whitespace().skip(1).collect();
        let st = binary().args(&args).output().unwrap();
        assert!(st.status.success(), "`{resume}`: {}", text(&st));
    }
    assert_eq!(std::fs::read_to_string(&study).unwrap(), body);
    assert!(verify_folder(&exp).is_ok_and(|v| v.state == scara_mc::results::ledger::FolderState::Finished));
    // A second run over it (--force) keeps the study file as well.
    let st = run(&study, &exp).arg("--force").output().unwrap();
    assert!(st.status.success(), "{}", text(&st));
    assert_eq!(std::fs::read_to_string(&study).unwrap(), body);
}

#[test]
fn a_symlinked_lock_leaves_its_target_unchanged() {
    let dir = scratch("ledger_lock_symlink");
    let study = dir.join("small.toml");
    std::fs::write(&study, SMALL).unwrap();
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let target = dir.join("out.txt");
    std::fs::write(&target, "mine").unwrap();
    std::os::unix::fs::symlink(&target, out.join(".scara-mc.lock")).unwrap();
    let st = run(&study, &out).output().unwrap();
    assert!(!st.status.success() && text(&st).contains(".scara-mc.lock"), "{}", text(&st));
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "mine");
    // A symlinked figures/ is refused too, and what it points to untouched.
    let (dir, _, out) = finished("ledger_figures_symlink");
    let elsewhere = dir.join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    std::os::unix::fs::symlink(&elsewhere, out.join("figures")).unwrap();
    let st = binary().arg("plot").arg(&out).output().unwrap();
    assert!(!st.status.success() && text(&st).contains("figures"), "{}", text(&st));
    assert_eq!(std::fs::read_dir(&elsewhere).unwrap().count(), 0);
}

#[test]
fn an_edited_shard_copy_is_not_used_from_another_directory() {
    let dir = scratch("ledger_shard_copy");
    let study = dir.join("small.toml");
    std::fs::write(&study, SMALL).unwrap();
    let shards: Vec<PathBuf> = (1..=2).map(|k| dir.join(format!("shard-{k}"))).collect();
    for (k, s) in shards.iter().enumerate() {
        let st = run(&study, s).arg("--shard").arg(format!("{}/2", k + 1)).output().unwrap();
        assert!(st.status.success(), "{}", text(&st));
    }
    let elsewhere = dir.join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let aggregate = |out: &Path| {
        binary().current_dir(&elsewhere).arg("aggregate").args(&shards).arg("--out").arg(out).output().unwrap()
    };
    let clean = dir.join("clean");
    let st = aggregate(&clean);
    assert!(st.status.success(), "{}", text(&st));
    // Shard 1's copy relabels the λ grid; the original is gone.
    let copy = shards[0].join("study.toml");
    let edited = std::fs::read_to_string(&copy).unwrap().replace("[3.0, 6.0, 12.0]", "[6.0, 12.0, 24.0]");
    std::fs::write(&copy, edited).unwrap();
    std::fs::rename(&study, dir.join("moved.toml")).unwrap();
    let merged = dir.join("merged");
    let st = aggregate(&merged);
    if st.status.success() {
        for f in ["detection.parquet", "summary.parquet", "runs.parquet"] {
            assert!(std::fs::read(clean.join(f)).unwrap() == std::fs::read(merged.join(f)).unwrap(), "{f}");
        }
    } else {
        assert!(text(&st).contains("shard-1") && text(&st).contains("study.toml"), "{}", text(&st));
        assert!(!merged.join("detection.parquet").exists());
    }
}

#[test]
fn an_aggregate_stopped_while_publishing_is_redone_without_force() {
    let dir = scratch("ledger_aggregate_redo");
    let study = dir.join("small.toml");
    std::fs::write(&study, SMALL).unwrap();
    let shards: Vec<PathBuf> = (1..=2).map(|k| dir.join(format!("shard-{k}"))).collect();
    for (k, s) in shards.iter().enumerate() {
        assert!(run(&study, s).arg("--shard").arg(format!("{}/2", k + 1)).status().unwrap().success());
    }
    let merged = dir.join("merged");
    let agg = || binary().arg("aggregate").args(&shards).arg("--out").arg(&merged).output().unwrap();
    assert!(agg().status.success());
    let whole = std::fs::read(merged.join("detection.parquet")).unwrap();
    // The state a kill between the renames leaves: files there, run.json
    // not, the ledger not yet written.
    std::fs::remove_file(merged.join("run.json")).unwrap();
    std::fs::remove_file(merged.join("summary.csv")).unwrap();
    rewrite_json(&merged.join("manifest.json"), "published");
    assert!(!verify_cli(&merged).status.success());
    let st = agg();
    assert!(st.status.success() && text(&st).contains("stopped before it finished (publishing"), "{}", text(&st));
    assert!(std::fs::read(merged.join("detection.parquet")).unwrap() == whole);
    assert!(verify_cli(&merged).status.success());
}

#[test]
fn a_resume_while_aggregate_reads_names_the_readers_not_a_dead_writer() {
    let dir = scratch("ledger_readers_lock");
    let study = dir.join("small.toml");
    std::fs::write(&study, SMALL).unwrap();
    let shard = dir.join("shard-1");
    assert!(run(&study, &shard).args(["--shard", "1/2"]).status().unwrap().success());
    // A reader's shared lock, as aggregate holds on each shard.
    let _reader = scara_mc::io::FolderLock::acquire(&shard, false).unwrap();
    let st = run(&study, &shard).args(["--shard", "1/2", "--resume"]).output().unwrap();
    let msg = text(&st);
    assert!(!st.status.success() && msg.contains("being read") && !msg.contains("PID"), "{msg}");
}

#[test]
fn readers_of_a_missing_folder_say_so_alike() {
    let dir = scratch("ledger_missing");
    let missing = dir.join("nothing");
    let mut messages = Vec::new();
    for args in [
        &["plot"][..],
        &["report"],
        &["calibrate", "--target-fa-per-hour", "1"],
        &["compare", "--a", "case=a", "--b", "case=b"],
    ] {
        let st = binary().arg(args[0]).arg(&missing).args(&args[1..]).output().unwrap();
        assert!(!st.status.success());
        let msg = String::from_utf8_lossy(&st.stderr).into_owned();
        assert!(msg.contains("no such folder"), "{args:?}: {msg}");
        messages.push(msg);
    }
    messages.dedup();
    assert_eq!(messages.len(), 1, "{messages:?}");
}

#[test]
fn report_under_no_verify_says_its_inputs_are_unverified() {
    let (_, _, out) = finished("ledger_report_unverified");
    let path = report::write_report_with(&out, Check::Trust).unwrap();
    let html = std::fs::read_to_string(path).unwrap();
    assert!(html.contains("Unverified"), "no banner");
    let v = verify_folder(&out);
    assert!(v.is_err_and(|e| e.to_string().contains("report.html")));
}
