//! `[study] stop = "when_answered"` (docs/MODEL.md §9.6): rounds of the
//! study's first replicates, stopped at the first whose decisions are all
//! settled; each round continues the one before it (only its new
//! replicates are simulated), and its tables are the fixed run's of that
//! many replicates.

use scara_mc::engine::{Backend, Engine};
use scara_mc::runner::{Look, RunOptions, run_to_stop};
use scara_mc::study::{Stop, Study};

use crate::support::{parse_study, refused_study};

/// answers.rs's stuck study (every stuck run loses control, no fault-free
/// one does), 400 replicates at most in rounds from 10: its compare
/// question's loss of control is settled after a few dozen pairs.
fn stuck() -> String {
    crate::answers::STUCK.replace("replicates = 40", "replicates = 400\nstop = \"when_answered\"\ncheck_every = 10")
}

fn options(out: &std::path::Path, threads: usize) -> RunOptions {
    RunOptions { threads, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), out) }
}

/// The looks without their timings.
fn decided(looks: &[Look]) -> Vec<(u32, usize, usize, Vec<String>)> {
    looks.iter().map(|l| (l.replicates, l.settled, l.decisions, l.open.clone())).collect()
}

#[test]
fn a_run_stops_at_its_first_settled_round_which_is_that_many_replicates_run_fixed() {
    let dir = crate::scratch("rounds_stuck");
    let study = parse_study(&stuck(), "stuck").unwrap();
    assert_eq!(study.stop, Stop::WhenAnswered { rounds: vec![10, 20, 40, 80, 160, 320, 400] });
    let (done, looks) = run_to_stop(&study, &options(&dir.join("two"), 2), |_| {}).unwrap();
    let last = looks.last().unwrap();
    assert!(last.replicates < 400 && last.settled == last.decisions, "{looks:?}");
    assert!(looks[..looks.len() - 1].iter().all(|l| l.settled < l.decisions), "it stops at the first settled look");
    // Every pair has B − A = 1, so the first look's expected stop holds:
    // the run stops at the first round at or past it.
    let expected = looks[0].expected_replicates.expect("a mean away from 0 settles") as u32;
    let rounds = [10, 20, 40, 80, 160, 320, 400];
    assert_eq!(Some(&last.replicates), rounds.iter().find(|&&b| b >= expected), "expected {expected}");
    assert_eq!(last.expected_replicates, Some(last.replicates as f64));
    assert!(done.answers.is_ok());
    // The same looks on one thread, and in chunks of 7.
    let (_, one) = run_to_stop(&study, &options(&dir.join("one"), 1), |_| {}).unwrap();
    assert_eq!(decided(&one), decided(&looks));
    let sevens = RunOptions { chunk: Some(7), ..options(&dir.join("sevens"), 2) };
    let (_, chunked) = run_to_stop(&study, &sevens, |_| {}).unwrap();
    assert_eq!(decided(&chunked), decided(&looks), "the looks do not depend on the chunking");
    // Each round after the first simulated only its new replicates.
    for (l, before) in looks.iter().skip(1).zip(&looks) {
        assert_eq!(l.simulated_replicates, l.replicates - before.replicates, "{l:?}");
    }
    let run_json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("two/run.json")).unwrap()).unwrap();
    let new = 2 * (last.replicates - looks[looks.len() - 2].replicates) as u64;
    assert_eq!(run_json["instances_computed"], new, "the last round simulated its new replicates alone");
    assert_eq!(run_json["instances"], 2 * last.replicates as u64);
    assert_eq!(run_json["round"]["number"], looks.len(), "run.json names the round");
    assert_eq!(run_json["round"]["replicates"], last.replicates);
    // The tables are the fixed run's of the stopping round's replicates,
    // and runs.parquet holds its rows, the rounds' in turn.
    let fixed_text = stuck()
        .replace("replicates = 400", &format!("replicates = {}", last.replicates))
        .replace("stop = \"when_answered\"\ncheck_every = 10\n", "");
    let fixed = parse_study(&fixed_text, "stuck").unwrap();
    assert_eq!(fixed.stop, Stop::AtReplicates);
    run_to_stop(&fixed, &options(&dir.join("fixed"), 2), |_| {}).unwrap();
    for f in ["summary.csv", "summary.parquet", "answers/stuck_against_fault_free.csv"] {
        let read = |d: &str| std::fs::read(dir.join(d).join(f)).unwrap();
        assert!(read("two") == read("fixed"), "{f} differs from the fixed run's");
    }
    assert_eq!(rows_by_replicate(&dir.join("two")), rows_by_replicate(&dir.join("fixed")));
    // rounds.json says where it stopped, and verify vouches for it.
    let rounds: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("two/rounds.json")).unwrap()).unwrap();
    assert_eq!(rounds["stopped_at_replicates"], last.replicates);
    assert_eq!(rounds["all_settled"], true);
    assert_eq!(rounds["decisions"][0]["settled_at_replicates"], last.replicates, "it settled at the stop");
    assert_eq!(rounds["replicates_run"], last.replicates, "each round continued the one before");
    scara_mc::results::ledger::verify(&dir.join("two")).expect("rounds.json is in the ledger");
    // Each chunk is kept once: inside runs.parquet, not also in parts/.
    let m = scara_mc::results::folder::Manifest::load(&dir.join("two")).unwrap();
    assert_eq!(m.inline.len() as u64, m.chunks);
    assert!(!dir.join("two/parts").exists(), "a finished run leaves no parts/");
    // The report says where it stopped and which intervals are anytime-valid.
    let report = std::fs::read_to_string(scara_mc::results::report::write_report(&dir.join("two")).unwrap()).unwrap();
    let stopped =
        format!("stopped at {} of at most 400 replicates per cell after {} looks", last.replicates, looks.len());
    assert!(report.contains("<h2>Stopped when answered</h2>") && report.contains(&stopped), "{stopped}");
    assert!(report.contains("are anytime-valid confidence sequences"));
    for l in &looks {
        let row = format!("<tr><td>{}</td><td>{} of {}</td>", l.replicates, l.settled, l.decisions);
        assert!(report.contains(&row), "a row per look: {row}");
    }
    let fixed_report =
        std::fs::read_to_string(scara_mc::results::report::write_report(&dir.join("fixed")).unwrap()).unwrap();
    assert!(!fixed_report.contains("Stopped when answered"), "a fixed run has no looks");
}

/// Shards of a sequential run each run their chunks of the whole study;
/// `aggregate` replays the rounds from their parts and stops where the
/// single run does, with its tables and runs.parquet byte for byte, the
/// chunks past the stop counted as unused.
#[test]
fn shards_of_a_sequential_run_aggregate_to_the_single_runs_stop() {
    let dir = crate::scratch("rounds_shards");
    let study = parse_study(&stuck(), "stuck").unwrap();
    let chunked = |d: &str| RunOptions { chunk: Some(20), ..options(&dir.join(d), 2) };
    let (_, single) = run_to_stop(&study, &chunked("single"), |_| {}).unwrap();
    let stop = single.last().unwrap().replicates;
    assert!(stop < 400, "it stops before the most: {single:?}");
    let shards: Vec<std::path::PathBuf> = (1..=3u64).map(|k| dir.join(format!("shard{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        let o = RunOptions { shard: (k as u64 + 1, 3), chunk: Some(20), ..options(d, 2) };
        let (done, looks) = run_to_stop(&study, &o, |_| {}).unwrap();
        assert!(looks.is_empty() && done.report.note.contains("shard"), "a shard answers nothing");
    }
    let merged = dir.join("merged");
    let report = scara_mc::runner::aggregate_shards(&shards, &merged, false, false).unwrap();
    assert!(report.note.contains(&format!("stopped at {stop} of at most 400")), "{}", report.note);
    for f in ["summary.csv", "summary.parquet", "runs.parquet", "answers/stuck_against_fault_free.csv"] {
        let read = |d: &std::path::Path| std::fs::read(d.join(f)).unwrap();
        assert!(read(&merged) == read(&dir.join("single")), "{f} differs from the single run's");
    }
    let rounds = |d: &std::path::Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(d.join("rounds.json")).unwrap()).unwrap()
    };
    let (a, b) = (rounds(&merged), rounds(&dir.join("single")));
    for key in ["stopped_at_replicates", "all_settled", "decisions", "replicates_run", "unused_rounds"] {
        assert_eq!(a[key], b[key], "{key}");
    }
    // The whole study is 2 cells × 400 replicates in chunks of 20 (per round's block).
    let whole = scara_mc::results::folder::Manifest::load(&shards[0]).unwrap().chunks;
    let used = scara_mc::results::folder::Manifest::load(&merged).unwrap().chunks;
    assert_eq!(a["unused_chunks"], whole - used);
    assert!(whole > used);
    assert_eq!(b["unused_chunks"], 0);
    let copy = |d: &std::path::Path| scara_mc::results::folder::Manifest::load(d).unwrap().study_copy;
    assert!(copy(&merged) && copy(&dir.join("single")), "study.toml is the tool's copy in both");
    scara_mc::results::ledger::verify(&merged).expect("rounds.json and the answers are in the ledger");
    // An aggregate stopped between two rounds' looks says so, and the next
    // aggregate replaces it without --force.
    let mut m = scara_mc::results::folder::Manifest::load(&merged).unwrap();
    m.replaying = true;
    m.save(&merged).unwrap();
    let why = scara_mc::results::ledger::verify(&merged).unwrap_err().to_string();
    assert!(why.contains("stopped before it found its stop"), "{why}");
    scara_mc::runner::aggregate_shards(&shards, &merged, false, false).unwrap();
    scara_mc::results::ledger::verify(&merged).unwrap();
    assert!(!scara_mc::results::folder::Manifest::load(&merged).unwrap().replaying);
}

/// runs.parquet's rows by cell and replicate, without the instance index
/// (a sequential run's instance order is its rounds').
fn rows_by_replicate(dir: &std::path::Path) -> polars::prelude::DataFrame {
    let runs = scara_mc::results::table::read_parquet(&dir.join("runs.parquet")).unwrap();
    let runs = runs.drop("index").unwrap();
    runs.sort(["cell", "replicate"], Default::default()).unwrap()
}

/// Interrupted in its second round and resumed, a run ends in the folder
/// of the run that was not interrupted.
#[test]
fn a_resumed_run_continues_its_round_and_stops_where_the_whole_run_does() {
    let dir = crate::scratch("rounds_resume");
    let text = stuck().replace("check_every = 10", "check_every = [10, 40]");
    let study = parse_study(&text, "stuck").unwrap();
    // Chunks of 20: round 1 (2 cells × 10) is one chunk, round 2 adds
    // three (2 cells × 30 new replicates).
    let chunked = |d: &str| RunOptions { chunk: Some(20), ..options(&dir.join(d), 2) };
    let (_, whole) = run_to_stop(&study, &chunked("whole"), |_| {}).unwrap();
    assert!(whole.len() >= 2, "the whole run goes past round 1: {whole:?}");
    let cut = RunOptions { stop_after: Some(1), ..chunked("cut") };
    let mut seen = Vec::new();
    let e = run_to_stop(&study, &cut, |l| seen.push(l.replicates)).err().expect("interrupted");
    assert!(e.downcast_ref::<scara_mc::runner::Interrupted>().is_some(), "{e}");
    assert_eq!(seen, [10], "stopped in the second round");
    let m = scara_mc::results::folder::Manifest::load(&dir.join("cut")).unwrap();
    assert_eq!((m.instances, m.done.len()), (80, 2), "round 2's manifest: round 1's chunk and one more done");
    // Round 1's files are there, but nothing vouches for them as this run's.
    let why = scara_mc::results::ledger::verify(&dir.join("cut")).unwrap_err().to_string();
    assert!(why.contains("lacks run.json") && why.contains("resume the run"), "{why}");
    let resumed = RunOptions { resume: true, ..chunked("cut") };
    let (_, after) = run_to_stop(&study, &resumed, |_| {}).unwrap();
    assert_eq!(decided(&after), decided(&whole), "every look, the one before the interrupt included");
    for f in ["summary.csv", "runs.parquet", "answers/stuck_against_fault_free.csv"] {
        let read = |d: &str| std::fs::read(dir.join(d).join(f)).unwrap();
        assert!(read("whole") == read("cut"), "{f} differs from the uninterrupted run's");
    }
    let rounds: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("cut/rounds.json")).unwrap()).unwrap();
    assert_eq!(rounds["resumed_at_round"], 2);
    assert_eq!(rounds["stopped_at_replicates"], whole.last().unwrap().replicates);
    let recorded: Vec<u32> =
        rounds["looks"].as_array().unwrap().iter().map(|l| l["replicates"].as_u64().unwrap() as u32).collect();
    assert_eq!(recorded, whole.iter().map(|l| l.replicates).collect::<Vec<_>>());
    assert_eq!(rounds["replicates_run"], whole.last().unwrap().replicates);
}

/// A trade-off on a coarse λ grid: settled before its most replicates, at
/// the λ*(h) the study run to its most gives, its sequences wider than
/// the fixed-n bounds on the same counts.
#[test]
fn a_trade_off_stops_early_at_the_lambda_stars_of_the_full_run() {
    // answers.rs's two noise levels on a coarse grid, asked for the trade-off.
    let text = crate::answers::TWO_NOISES
        .replace("replicates = 1000", "replicates = 32000\nstop = \"when_answered\"\ncheck_every = 2000")
        .replace(
            "lambda = [3, 3.2, 3.4, 3.6, 3.8, 4, 5, 6, 8, 10, 14, 20, 30, 50, 80]",
            "lambda = [3, 5, 10, 20, 50]\nalarms = false",
        )
        .replace("kind = \"calibrate\"", "kind = \"trade-off\"")
        .replace("on = { \"noise.sigma\" = 1e-6 }\n", "")
        .replace("name = \"at_low_noise\"", "name = \"tradeoff\"");
    let dir = crate::scratch("rounds_tradeoff");
    let study = parse_study(&text, "tradeoff").unwrap();
    let (_, looks) = run_to_stop(&study, &options(&dir.join("seq"), 2), |_| {}).unwrap();
    let last = looks.last().unwrap();
    assert!(last.replicates < 32000 && last.settled == last.decisions, "{looks:?}");
    let full = study.round(32000);
    let full = Study { stop: Stop::AtReplicates, ..full };
    run_to_stop(&full, &options(&dir.join("full"), 2), |_| {}).unwrap();
    let star = |d: &str| {
        let csv = scara_mc::results::table::read_csv(&dir.join(d).join("answers/tradeoff.csv")).unwrap();
        scara_mc::results::table::f64_column(&csv, "lambda_star@fa_per_hour=300").unwrap()
    };
    assert_eq!(star("seq"), star("full"), "the settled λ*(h) are the full run's");
    // rounds.json gives each decision's round: the look from which on it
    // stayed settled, every one of them by the stop.
    let rounds: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("seq/rounds.json")).unwrap()).unwrap();
    let decisions = rounds["decisions"].as_array().unwrap();
    assert_eq!(decisions.len(), last.decisions);
    for d in decisions {
        let at = d["settled_at_replicates"].as_u64().expect("settled") as u32;
        let name = d["decision"].as_str().unwrap().to_string();
        let from = looks.iter().position(|l| l.replicates == at).expect("a look's replicates");
        assert!(looks[from..].iter().all(|l| l.settled_decisions.contains(&name)), "{name} settled from {at} on");
        assert!(from == 0 || !looks[from - 1].settled_decisions.contains(&name), "{name} not settled before {at}");
    }
    assert!(decisions.iter().any(|d| d["settled_at_replicates"] != last.replicates), "some settle before the stop");
    let cal = scara_mc::results::table::read_csv(&dir.join("seq/calibration.csv")).unwrap();
    let col = |n: &str| scara_mc::results::table::f64_column(&cal, n).unwrap();
    for (cs, fixed) in col("false_alarms_per_hour_cs_hi").iter().zip(col("false_alarms_per_hour_hi")) {
        if let (Some(cs), Some(fixed)) = (cs, fixed) {
            assert!(*cs > fixed, "the sequence's bound {cs} is wider than the fixed-n {fixed}");
        }
    }
}

/// Without common random numbers a round's runs are still the full
/// study's first ones: the key is cell · R + replicate with the full R.
#[test]
fn a_rounds_runs_meet_the_full_studys_draws() {
    let text = stuck().replace("seed = 5", "seed = 5\ncommon_random_numbers = false");
    let study = parse_study(&text, "stuck").unwrap();
    let round = study.round(20);
    for (cell, r) in [(0u32, 0u32), (0, 19), (1, 0), (1, 7), (1, 12)] {
        let (a, b) = (round.instance(round.index_of(cell, r)), study.instance(cell * 400 + r));
        assert_eq!(a.rng_key, b.rng_key);
        assert_eq!(a.fault.onset, b.fault.onset);
        assert_eq!(a.plant.payload, b.plant.payload);
        assert_eq!(a.rng_key, cell * 400 + r);
        assert_eq!((a.cell, a.replicate), (cell, r));
    }
}

/// A round's instances are the rounds' before it, then its new
/// replicates cell by cell: round 1 (10 per cell) is round 2's first
/// instances, and round 2's next are replicates 10 to 19 of cell 0, then
/// of cell 1.
#[test]
fn a_rounds_instances_are_the_round_before_then_its_new_replicates() {
    let study = parse_study(&stuck(), "stuck").unwrap();
    let (one, two) = (study.round(10), study.round(20));
    let ends = |s: &Study| s.round_ends().collect::<Vec<_>>();
    assert_eq!((ends(&one), ends(&two)), (vec![10], vec![10, 20]));
    let order: Vec<(u32, u32)> = (0..40).map(|i| two.cell_and_replicate(i)).collect();
    let expected: Vec<(u32, u32)> = [(0, 0..10), (1, 0..10), (0, 10..20), (1, 10..20)]
        .into_iter()
        .flat_map(|(c, rs)| rs.map(move |r| (c, r)))
        .collect();
    assert_eq!(order, expected);
    for i in 0..20 {
        assert_eq!(one.instance(i).rng_key, two.instance(i).rng_key, "round 1 is round 2's first instances");
    }
    for (i, &(c, r)) in expected.iter().enumerate() {
        assert_eq!(two.index_of(c, r), i as u32);
    }
    // A study run at its replicates keeps one block, cell-major.
    let fixed = parse_study(crate::answers::STUCK, "stuck").unwrap();
    assert_eq!(ends(&fixed), vec![fixed.replicates]);
    assert_eq!(fixed.cell_and_replicate(fixed.replicates + 3), (1, 3));
}

#[test]
fn a_stop_without_questions_or_with_bad_rounds_is_refused() {
    let stuck = stuck();
    let plain = stuck[..stuck.find("[[question]]").unwrap()].to_string();
    let cases = [
        (plain.clone(), "but it asks none"),
        (stuck.replace("check_every = 10", "check_every = [20, 10]"), "rise from at least 1"),
        (stuck.replace("check_every = 10", "check_every = [10, 500]"), "beyond the 400 replicates"),
        (stuck.replace("check_every = 10", "check_every = 0"), "a first round of 0"),
        (stuck.replace("stop = \"when_answered\"\n", ""), "sets the rounds of stop"),
        (stuck.replace("stop = \"when_answered\"", "stop = \"sometime\""), "unknown variant"),
    ];
    for (text, want) in cases {
        let e = refused_study(&text, "stuck");
        assert!(e.contains(want), "{want}: {e}");
    }
}

/// `run` prints after each unsettled look where the rates seen say it will
/// stop, and it stops there (every stuck pair has B − A = 1, so the first
/// look's prediction holds).
#[test]
fn each_look_prints_the_round_it_expects_to_stop_at() {
    let dir = crate::scratch("rounds_expected_line");
    let path = dir.join("stuck.toml");
    std::fs::write(&path, stuck()).unwrap();
    let out = crate::support::binary()
        .args(["run", "--backend", "cpu", "--precision", "f32", "--out"])
        .arg(dir.join("out"))
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success());
    let err = String::from_utf8(out.stderr).unwrap().replace("\n    ", " ");
    let stopped: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("out/rounds.json")).unwrap()).unwrap();
    let stop = stopped["stopped_at_replicates"].as_u64().unwrap();
    let looks = stopped["looks"].as_array().unwrap();
    assert!(looks.len() > 1, "{err}");
    assert_eq!(err.matches("every round to the most, if none settles the questions: about").count(), 1, "{err}");
    assert_eq!(err.matches("estimate: about").count(), 1, "later rounds are priced by their looks: {err}");
    let expecting = err.lines().filter(|l| l.starts_with("round of")).filter(|l| l.contains("0 of 1 decisions"));
    let expected: Vec<&str> = expecting.collect();
    assert_eq!(expected.len(), looks.len() - 1, "{err}");
    for line in expected {
        assert!(line.contains(&format!("expected to stop at the round of {stop},")), "{line}");
    }
}
