//! `[output] runs = false`: a run that keeps no per-instance rows writes the
//! same summary and detection tables, byte for byte, as the run with rows,
//! fresh, resumed after an interrupt and from shards; its parts carry each
//! cell's summary state, small where the cell is large; its folder is a
//! small share of the one with rows and is vouched for by `verify`.

use std::path::{Path, PathBuf};

use scara_mc::engine::{Backend, Engine};
use scara_mc::results::folder::{Manifest, PartKind};
use scara_mc::results::ledger::{FolderState, verify_folder};
use scara_mc::runner::{RunOptions, aggregate_shards, run_study};
use scara_mc::study::Study;

use crate::support::refused_study;

const TABLES: [&str; 4] = ["summary.parquet", "summary.csv", "detection.parquet", "detection.csv"];

fn without_rows(text: &str) -> String {
    format!("{text}\n[output]\nruns = false\n")
}

fn opts(out: &Path, chunk: u64) -> RunOptions {
    RunOptions { chunk: Some(chunk), threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), out) }
}

fn load(dir: &Path, name: &str, text: &str) -> Study {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    Study::load(&path).unwrap()
}

fn assert_same(a: &Path, b: &Path, files: &[&str]) {
    for f in files {
        let (x, y) = (std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap());
        assert!(x == y, "{f} differs between {} and {}", a.display(), b.display());
    }
}

/// The bytes of every file under `dir`.
fn folder_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| if p.is_dir() { folder_bytes(&p) } else { std::fs::metadata(&p).unwrap().len() })
        .sum()
}

#[test]
fn a_run_without_rows_writes_the_tables_of_the_run_with_them() {
    let dir = crate::scratch("rows_mixed");
    // Every rule, staggered onsets, stuck sensors that lose control; 36
    // cells of 6 runs in chunks of 25, so cells straddle chunks.
    let text = crate::evaluate::MIXED.replace("replicates = 30", "replicates = 6");
    let with = load(&dir, "with.toml", &text);
    let without = load(&dir, "without.toml", &without_rows(&text));
    assert!(with.write_alarms && !without.write_alarms, "no alarm rows either");
    let rows = dir.join("rows");
    run_study(&with, &opts(&rows, 25)).unwrap();

    let fresh = dir.join("fresh");
    let report = run_study(&without, &opts(&fresh, 25)).unwrap();
    assert_same(&rows, &fresh, &TABLES);
    // The printed summary too, but for where to find the rows.
    let printed = run_study(&with, &opts(&dir.join("rows2"), 25)).unwrap().summary_text;
    assert!(printed.contains("`diverged_step` in runs.parquet"), "some runs lose control");
    assert_eq!(report.summary_text, printed.replace(", `diverged_step` in runs.parquet", ""));
    for gone in ["runs.parquet", "alarms.parquet", "parts"] {
        assert!(!fresh.join(gone).exists(), "{gone} is not kept");
    }
    let run_json = std::fs::read_to_string(fresh.join("run.json")).unwrap();
    assert!(!run_json.contains("runs.parquet"), "run.json lists no runs.parquet");
    let verified = verify_folder(&fresh).unwrap();
    assert_eq!(verified.state, FolderState::Finished, "{:?}", verified.lines);
    assert!(Manifest::load(&fresh).unwrap().parts_removed);

    // Interrupted after 3 chunks, resumed and interrupted again at once,
    // one state part lost: the same tables.
    let cut = dir.join("cut");
    run_study(&without, &RunOptions { stop_after: Some(3), ..opts(&cut, 25) }).unwrap_err();
    run_study(&without, &RunOptions { resume: true, stop_after: Some(0), ..opts(&cut, 25) }).unwrap_err();
    std::fs::remove_file(PartKind::Runs.path(&cut, 1)).unwrap();
    let resumed = run_study(&without, &RunOptions { resume: true, ..opts(&cut, 25) }).unwrap();
    assert_eq!(resumed.instances, without.instance_count() - 50, "chunks 0 and 2 kept, chunk 1 redone");
    assert_same(&rows, &cut, &TABLES);

    // Three shards merged by `aggregate`: the same tables.
    let shards: Vec<PathBuf> = (1..=3u64).map(|k| dir.join(format!("shard{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        run_study(&without, &RunOptions { shard: (k as u64 + 1, 3), ..opts(d, 25) }).unwrap();
    }
    let merged = dir.join("merged");
    aggregate_shards(&shards, &merged, false, false).unwrap();
    assert_same(&rows, &merged, &TABLES);
    assert!(!merged.join("runs.parquet").exists());

    // A finished run without rows has removed its parts: nothing to resume
    // or merge, said so.
    let again = run_study(&without, &RunOptions { resume: true, ..opts(&fresh, 25) }).unwrap_err();
    assert!(format!("{again:#}").contains("keeps no rows"), "{again:#}");
    let merge = aggregate_shards(std::slice::from_ref(&fresh), &dir.join("m2"), false, false).unwrap_err();
    assert!(format!("{merge:#}").contains("nothing to merge"), "{merge:#}");
}

/// `runs = { sample = 2 }`: runs.parquet holds each cell's first two
/// replicates, the rows the full run has for them, and the tables are the
/// full run's; fresh, resumed and from shards alike.
#[test]
fn a_run_keeping_a_sample_of_rows_keeps_those_rows_and_every_table() {
    use scara_mc::results::table::read_parquet;
    let dir = crate::scratch("rows_sample");
    let text = crate::evaluate::MIXED.replace("replicates = 30", "replicates = 6");
    let with = load(&dir, "with.toml", &text);
    let sampled = load(&dir, "sample.toml", &format!("{text}\n[output]\nruns = {{ sample = 2 }}\n"));
    assert_eq!(sampled.sample_runs(), Some(2));
    let capped = load(&dir, "capped.toml", &format!("{text}\n[output]\nruns = {{ sample = 100 }}\n"));
    assert_eq!(capped.sample_runs(), Some(6), "a sample is at most the cell's replicates");
    let (rows, fresh, cut, merged) = (dir.join("rows"), dir.join("fresh"), dir.join("cut"), dir.join("merged"));
    run_study(&with, &opts(&rows, 25)).unwrap();
    run_study(&sampled, &opts(&fresh, 25)).unwrap();
    assert_same(&rows, &fresh, &TABLES);
    let all = read_parquet(&rows.join("runs.parquet")).unwrap();
    let want = scara_mc::results::runs::first_replicates(&all, 2).unwrap();
    let got = read_parquet(&fresh.join("runs.parquet")).unwrap();
    assert_eq!(got.height(), 36 * 2);
    assert!(got.equals_missing(&want), "the sample is the full run's rows of replicates 0 and 1");
    for gone in ["alarms.parquet", "parts"] {
        assert!(!fresh.join(gone).exists(), "{gone} is not kept");
    }
    assert_eq!(verify_folder(&fresh).unwrap().state, FolderState::Finished);
    // In chunks of 3, every other chunk keeps no sampled row: an empty part.
    let small = dir.join("small");
    run_study(&sampled, &opts(&small, 3)).unwrap();
    assert!(read_parquet(&small.join("runs.parquet")).unwrap().equals_missing(&want));
    assert_same(&rows, &small, &TABLES);

    run_study(&sampled, &RunOptions { stop_after: Some(4), ..opts(&cut, 25) }).unwrap_err();
    std::fs::remove_file(PartKind::Sample.path(&cut, 2)).unwrap();
    run_study(&sampled, &RunOptions { resume: true, ..opts(&cut, 25) }).unwrap();
    assert_same(&fresh, &cut, &["runs.parquet"]);
    assert_same(&rows, &cut, &TABLES);

    let shards: Vec<PathBuf> = (1..=2u64).map(|k| dir.join(format!("shard{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        run_study(&sampled, &RunOptions { shard: (k as u64 + 1, 2), ..opts(d, 25) }).unwrap();
    }
    aggregate_shards(&shards, &merged, false, false).unwrap();
    assert_same(&fresh, &merged, &["runs.parquet"]);
    assert_same(&rows, &merged, &TABLES);

    // An interrupted sample run started over with --force: its sample
    // parts are the tool's own, removed, not kept as the user's.
    let forced = dir.join("forced");
    // (in chunks of 7, so the run after it, in 9 chunks of 25, writes over
    // none of its chunks 9 to 11)
    run_study(&sampled, &RunOptions { stop_after: Some(12), ..opts(&forced, 7) }).unwrap_err();
    assert!(PartKind::Sample.path(&forced, 11).exists());
    run_study(&sampled, &RunOptions { force: true, ..opts(&forced, 25) }).unwrap();
    assert!(!forced.join("parts").exists(), "no part left behind");
    assert_same(&rows, &forced, &TABLES);

    // A compare question asked of the sample afterwards is refused: its
    // answer would be the sample's.
    let ask = "[[question]]\nname = \"gen\"\nkind = \"compare\"\na = { \"residual.generator\" = \"series_parallel\" }\nb = { \"residual.generator\" = \"parallel\" }\nby = [\"case\", \"detector.rule\"]\n";
    let questions = Study::questions_in(&format!("{text}\n{ask}"), "ask.toml").unwrap();
    let check = scara_mc::results::ledger::Check::Verify;
    let why = match scara_mc::results::answers::answer_with(&fresh, &questions, check, "answer") {
        Ok(_) => panic!("a compare question answered on a sample"),
        Err(e) => e,
    };
    assert!(format!("{why:#}").contains("would be the sample's"), "{why:#}");
    let answered = scara_mc::results::answers::answer_with(&rows, &questions, check, "answer");
    assert!(answered.is_ok(), "the folder with every row answers it: {:?}", answered.err());
}

/// A `when_answered` trade-off that keeps no rows stops at the round the
/// one with rows stops at, with the same looks and tables; interrupted
/// after a finished round (its parts removed), it runs that round again.
#[test]
fn a_sequential_run_without_rows_stops_where_the_one_with_them_does() {
    use scara_mc::runner::{Look, run_and_answer, run_to_stop};
    let text = crate::answers::TWO_NOISES
        .replace("replicates = 1000", "replicates = 8000\nstop = \"when_answered\"\ncheck_every = 1000")
        .replace("lambda = [3, 3.2, 3.4, 3.6, 3.8, 4, 5, 6, 8, 10, 14, 20, 30, 50, 80]", "lambda = [3, 5, 10, 20, 50]")
        .replace("kind = \"calibrate\"", "kind = \"trade-off\"")
        .replace("on = { \"noise.sigma\" = 1e-6 }\n", "")
        .replace("name = \"at_low_noise\"", "name = \"tradeoff\"");
    let dir = crate::scratch("rows_rounds");
    let with = load(&dir, "with.toml", &text.replace("[evaluate]", "[evaluate]\nalarms = false"));
    let without = load(&dir, "without.toml", &without_rows(&text));
    let decided = |looks: &[Look]| -> Vec<(u32, usize, usize)> {
        looks.iter().map(|l| (l.replicates, l.settled, l.decisions)).collect()
    };
    let (rows, fresh, cut) = (dir.join("rows"), dir.join("fresh"), dir.join("cut"));
    let (_, with_looks) = run_to_stop(&with, &opts(&rows, 4000), |_| {}).unwrap();
    let (_, looks) = run_to_stop(&without, &opts(&fresh, 4000), |_| {}).unwrap();
    assert!(looks.len() >= 2, "more than one round: {looks:?}");
    assert_eq!(decided(&looks), decided(&with_looks));
    let tables = [TABLES.as_slice(), &["calibration.csv", "answers/tradeoff.csv"]].concat();
    assert_same(&rows, &fresh, &tables);
    assert!(Manifest::load(&fresh).unwrap().parts_removed, "the parts go once the run has stopped");
    // The tables are the fixed run's of the stopping round's replicates.
    let b = looks.last().unwrap().replicates;
    let fixed = Study { stop: scara_mc::study::Stop::AtReplicates, ..without.round(b) };
    let fixed = Study { earlier_rounds: Vec::new(), ..fixed };
    run_and_answer(&fixed, &opts(&dir.join("fixed"), 4000)).unwrap();
    assert_same(&fresh, &dir.join("fixed"), &tables);
    // Killed once the first round was published and answered.
    run_and_answer(&without.round(1000), &opts(&cut, 4000)).unwrap();
    assert!(Manifest::load(&cut).unwrap().parts_removed);
    let (_, resumed) = run_to_stop(&without, &RunOptions { resume: true, ..opts(&cut, 4000) }, |_| {}).unwrap();
    assert_eq!(decided(&resumed), decided(&looks));
    assert_same(&fresh, &cut, &tables);
}

/// A short study of two cells, one larger than a sketch keeps exactly.
const LARGE: &str = r#"
[study]
seed = 5
replicates = 70000
episode = 0.1
t_arm = 0.0
[noise]
sigma = 2e-5
[residual]
weights = "builtin:increment"
[detector]
lambda = 5.0
[fault]
type = "bias"
joints = { one_of = [1, 2, 3] }
magnitude = { log_uniform = [1e-4, 1e-2] }
onset = { uniform = [0.02, 0.08] }
[sweep]
detector.h = [1, 3]
"#;

/// A cell of more runs than [`Sketch::EXACT_MAX`] is sketched in bucket
/// form from its first run (docs/MODEL.md §11.1), so a chunk's summary
/// state is a few buckets per column, not the chunk's values: the state
/// parts are a small share of the rows, and the tables still match.
#[test]
fn a_large_cell_keeps_small_state_parts_and_the_same_tables() {
    let dir = crate::scratch("rows_large");
    let with = load(&dir, "with.toml", LARGE);
    let without = load(&dir, "without.toml", &without_rows(LARGE));
    let (rows, fresh, cut) = (dir.join("rows"), dir.join("fresh"), dir.join("cut"));
    let chunk = 16384;
    run_study(&with, &opts(&rows, chunk)).unwrap();
    run_study(&without, &RunOptions { estimate: true, quiet: true, ..opts(&fresh, chunk) }).unwrap();
    assert_same(&rows, &fresh, &TABLES[..2]);
    run_study(&without, &RunOptions { stop_after: Some(4), ..opts(&cut, chunk) }).unwrap_err();
    let row_bytes = std::fs::metadata(rows.join("runs.parquet")).unwrap().len() as f64;
    let state_bytes: u64 = (0..4).map(|c| std::fs::metadata(PartKind::Runs.path(&cut, c)).unwrap().len()).sum();
    let share = state_bytes as f64 / (row_bytes * 4.0 * chunk as f64 / with.instance_count() as f64);
    assert!(share < 0.10, "the state parts are {:.1} % of the rows they stand for", 100.0 * share);
    // The estimate bounds the parts from above, within a few times: a
    // bucket-form cell's state stops growing with its runs.
    let run_json: serde_json::Value = serde_json::from_slice(&std::fs::read(fresh.join("run.json")).unwrap()).unwrap();
    let estimated = run_json["estimate"]["output_bytes"].as_f64().unwrap();
    let parts = state_bytes as f64 / 4.0 * with.instance_count().div_ceil(chunk as usize) as f64;
    assert!(estimated >= parts && estimated <= 4.0 * parts, "estimated {estimated} B for {parts} B of parts");
    run_study(&without, &RunOptions { resume: true, ..opts(&cut, chunk) }).unwrap();
    assert_same(&rows, &cut, &TABLES[..2]);
    let share = folder_bytes(&fresh) as f64 / folder_bytes(&rows) as f64;
    assert!(share <= 0.10, "the folder without rows is {:.1} % of the one with them", 100.0 * share);
    // In rounds of 30,000 and 70,000 replicates, the second continuing the
    // first: round 1's states are exact sketches, round 2's in bucket form,
    // and the merged tables are still the fixed run's.
    let seq = Study { stop: scara_mc::study::Stop::WhenAnswered { rounds: vec![30000, 70000] }, ..without.clone() };
    let rounds = dir.join("rounds");
    let round = |b: u32, extend: bool| {
        let o = RunOptions { resume: extend, extend, keep_parts: true, ..opts(&rounds, chunk) };
        run_study(&seq.round(b), &o).unwrap()
    };
    assert_eq!(round(30000, false).instances, 60000);
    assert_eq!(round(70000, true).instances, 80000, "round 2 simulates its new replicates alone");
    assert_same(&rows, &rounds, &TABLES[..2]);
    assert!(!Manifest::load(&rounds).unwrap().parts_removed, "a round keeps its parts for the next");
}

#[test]
fn a_study_without_rows_refuses_what_needs_them() {
    let base =
        "[study]\nseed = 1\nreplicates = 4\n[residual]\nweights = \"builtin:increment\"\n[fault]\ntype = \"none\"\n";
    let compare = format!(
        "{base}[sweep]\ndetector.h = [1, 2]\n[[question]]\nname = \"h\"\nkind = \"compare\"\na = {{ \"detector.h\" = 1 }}\nb = {{ \"detector.h\" = 2 }}\n"
    );
    let why = refused_study(&without_rows(&compare), "compare");
    assert!(why.contains("output.runs") && why.contains("runs.parquet"), "{why}");
    let alarms = format!("{base}[evaluate]\nh = [1]\nlambda = [4.0]\nalarms = true\n");
    let why = refused_study(&without_rows(&alarms), "alarms");
    assert!(why.contains("evaluate.alarms"), "{why}");
    let typo = refused_study(&format!("{base}[output]\nrows = false\n"), "typo");
    assert!(typo.contains("output"), "{typo}");
    for bad in ["{ sample = 0 }", "\"some\"", "{ sample = 2, every = 3 }", "{ sample = 1.5 }"] {
        let why = refused_study(&format!("{base}[output]\nruns = {bad}\n"), "bad");
        assert!(why.contains("output.runs") && why.contains("sample = N"), "{bad}: {why}");
    }
    let sampled = format!("{}[output]\nruns = {{ sample = 2 }}\n", compare);
    let why = refused_study(&sampled, "compare_sample");
    assert!(why.contains("only a sample"), "{why}");
}
