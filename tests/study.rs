use scara_mc::engine::reference as sim;
use scara_mc::study::Study;

use crate::support::{parse_study, refused_study};
use crate::{repo, scratch};

const BASE: &str = r#"
[study]
seed = 11
replicates = 40
[noise]
sigma = 1e-5
[plant]
payload = { uniform = [0.0, 0.05] }
[fault]
type = "bias"
joints = { one_of = [1, 2, 3] }
magnitude = { log_uniform = [1e-4, 1e-2] }
onset = { uniform = [2.0, 8.0] }
[residual]
weights = "builtin:increment"
[sweep]
detector.h = [1, 3]
fault.type = ["bias", "drift", "none"]
"#;

fn parse(text: &str) -> Result<Study, String> {
    parse_study(text, "test")
}

fn refused(text: &str) -> String {
    refused_study(text, "test")
}

#[test]
fn a_sweep_crosses_every_value_and_draws_stay_in_their_ranges() {
    let study = parse(BASE).unwrap();
    assert_eq!(study.cells.len(), 6);
    assert_eq!(study.instance_count(), 240);
    let instances = study.instances();
    let mut joints_seen = [0; 3];
    for i in &instances {
        assert!((0.0..=0.05).contains(&i.plant.payload));
        if i.fault.kind != scara_mc::model::faults::FaultKind::None {
            assert!((1e-4..=1e-2).contains(&i.fault.magnitude));
            assert_eq!(i.fault.joint_mask.count_ones(), 1);
            joints_seen[i.fault.joint_mask.trailing_zeros() as usize] += 1;
        }
        assert!((2.0..=8.0).contains(&i.fault.onset));
        assert_eq!(i.fault.onset_step, scara_mc::model::faults::first_step_at(i.fault.onset, 0.01));
    }
    assert!(joints_seen.iter().all(|&n| n > 30), "one_of picks every joint: {joints_seen:?}");
    let hs: Vec<u32> = study.cells.iter().map(|c| study.instance(c_index(&study, c)).detector.h).collect();
    assert_eq!(hs, vec![1, 1, 1, 3, 3, 3]);
}

fn c_index(study: &Study, cell: &scara_mc::study::Cell) -> u32 {
    let pos = study.cells.iter().position(|c| std::ptr::eq(c, cell)).unwrap();
    pos as u32 * study.replicates
}

#[test]
fn outcomes_do_not_depend_on_batching() {
    let study = parse(BASE).unwrap();
    let instances = study.instances();
    let whole = sim::run_batch(&instances, &study.context, &|_| {});
    let mut pieces = Vec::new();
    let mut at = 0;
    for len in [7, 1, 53, 100, 79] {
        pieces.extend(sim::run_batch(&instances[at..at + len], &study.context, &|_| {}));
        at += len;
    }
    assert_eq!(at, instances.len());
    assert_eq!(whole, pieces);
    // Re-expanding a single instance by its index gives the same arm.
    assert_eq!(study.instance(123), instances[123]);
}

#[test]
fn the_same_seed_twice_gives_identical_files() {
    let dir = scratch("same_seed");
    let path = dir.join("study.toml");
    std::fs::write(
        &path,
        BASE.replace("replicates = 40", "replicates = 5").replace("builtin:increment", "builtin:absolute"),
    )
    .unwrap();
    let study = Study::load(&path).unwrap();
    let mut files = Vec::new();
    for run in ["a", "b"] {
        let out = dir.join(run);
        let opts = scara_mc::runner::RunOptions {
            threads: 2,
            ..scara_mc::runner::RunOptions::new(Default::default(), out.clone())
        };
        scara_mc::runner::run_study(&study, &opts).unwrap();
        files.push(["runs.parquet", "summary.parquet", "summary.csv"].map(|f| std::fs::read(out.join(f)).unwrap()));
    }
    assert_eq!(files[0], files[1]);
    // A different seed changes the draws.
    let other = Study::from_text(&BASE.replace("seed = 11", "seed = 12"), "x", &dir, "x").unwrap();
    assert_ne!(other.instance(0), Study::from_text(BASE, "x", &dir, "x").unwrap().instance(0));
}

#[test]
fn running_into_a_folder_with_a_run_needs_force_or_resume() {
    let dir = scratch("force");
    let study = Study::load(&repo().join("studies/paper.toml")).unwrap();
    let opts = scara_mc::runner::RunOptions {
        threads: 1,
        ..scara_mc::runner::RunOptions::new(Default::default(), dir.clone())
    };
    scara_mc::runner::run_study(&study, &opts).unwrap();
    let err = scara_mc::runner::run_study(&study, &opts).err().unwrap().to_string();
    assert!(err.contains("already holds a run") && err.contains("--force") && err.contains("--resume"), "{err}");
    scara_mc::runner::run_study(&study, &scara_mc::runner::RunOptions { force: true, ..opts }).unwrap();
}

#[test]
fn each_kind_of_bad_study_is_refused_with_its_field_and_reason() {
    let ok = "[study]\nseed = 1\n";
    assert!(parse(ok).is_ok());
    let cases: &[(&str, &[&str])] = &[
        ("[study]\nseed = 1\n[detector]\nhh = 3\n", &["field `detector", "unknown field `hh`"]),
        ("[study]\nseed = 1\n[detector]\nh = 0\n", &["field `detector.h`", "at least 1"]),
        (
            "[study]\nseed = 1\n[controller]\nswitching = \"oracle\"\noracle_delay = 1e12\n",
            &["field `controller.oracle_delay`", "at most 3600"],
        ),
        (
            "[study]\nseed = 1\n[controller]\noracle_delay = -1.0\n",
            &["field `controller.oracle_delay`", "zero or positive"],
        ),
        (
            "[study]\nseed = 1\n[detector]\nh = \"three\"\n",
            &["field `detector.h`", "must be a whole number from 0 to 4294967295, got the text \"three\""],
        ),
        ("[study]\nseed = 1\n[noise]\nsigma = -0.1\n", &["field `noise.sigma.1`", "zero or positive"]),
        (
            "[study]\nseed = 1\n[trajectory]\nwaypoints = [[1.0, 0.5, 0.2], [0.5, 1.0, 0.2]]\n",
            &["field `trajectory.waypoints`", "kind = \"waypoints\""],
        ),
        (
            "[study]\nseed = 1\n[trajectory]\nkind = \"waypoints\"\nwaypoints = [[1.0, 0.5, 0.2]]\n",
            &["field `trajectory.waypoints`", "at least two"],
        ),
        (
            "[study]\nseed = 1\n[trajectory]\nkind = \"waypoints\"\nwaypoints = [[1.0, 0.5, 0.2], [0.5, 1.0, 0.2]]\nsegment_time = 0\n",
            &["field `trajectory.segment_time`", "at least one control period"],
        ),
        (
            "[study]\nseed = 1\n[trajectory]\nkind = \"waypoints\"\nwaypoints = [[1.0, 0.5, 0.2], [2.5, 0.0, 0.2]]\n",
            &["field `trajectory`", "leaves the workspace"],
        ),
        ("[study]\nseed = 1\n[fault]\ntype = \"bias\"\nonset = 12.0\n", &["field `fault.onset`", "[0, 10)"]),
        ("[study]\nseed = 1\n[fault]\ntype = \"bias\"\nonset = { uniform = [5.0, 11.0] }\n", &["field `fault.onset`"]),
        (
            "[study]\nseed = 1\n[trajectory]\ncenter = [1.8, 0.0, 0.5]\n",
            &["field `trajectory`", "leaves the workspace at t ="],
        ),
        (
            "[study]\nseed = 1\n[fault]\ntype = \"bias\"\njoints = [4]\n",
            &["field `fault.joints`", "joint 4 does not exist"],
        ),
        ("[study]\nseed = 1\n[fault]\ntype = \"bias\"\njoints = [1, 1]\n", &["field `fault.joints`", "twice"]),
        ("[study]\nseed = 1\n[fault]\ntype = \"gremlin\"\n", &["field `fault.type`", "unknown variant `gremlin`"]),
        (
            "[study]\nseed = 1\n[fault]\ntype = \"bias\"\nmagnitude = { log_uniform = [0.0, 1.0] }\n",
            &["field `fault.magnitude`", "positive"],
        ),
        (
            "[study]\nseed = 1\n[fault]\ntype = \"loss_of_effectiveness\"\nmagnitude = 1.5\n",
            &["field `fault.magnitude`", "[0, 1]"],
        ),
        ("[study]\nseed = 1\n[fault]\nmagnitude = { normal = [0, 1] }\n", &["field `fault.magnitude`", "uniform"]),
        ("[noise]\nsigma = 0.0\n", &["field `study`", "missing field"]),
        ("[study]\nseed = 1\nepisode = 10.005\n", &["field `study.episode`", "whole number of control periods"]),
        ("[study]\nseed = 1\nt_arm = 10.0\n", &["field `study.t_arm`", "below the episode length"]),
        (
            "[study]\nseed = 1\n[residual]\nweights = \"no/such.json\"\n",
            &["field `residual.weights`", "no/such.json: no such file"],
        ),
        ("[study]\nseed = 1\n[residual]\nwindow = 0\n", &["field `residual.window`"]),
        (
            "[study]\nseed = 1\n[detector]\nrule = \"classifier\"\n",
            &["field `detector.classifier`", "needs a classifier"],
        ),
        ("[study]\nseed = 1\n[controller]\nmbar = [0.03, 0.0, 0.03]\n", &["field `controller.mbar.2`", "positive"]),
        ("[study]\nseed = 1\n[controller]\nk2 = [1.0, 2.0]\n", &["field `controller.k2`"]),
        ("[study]\nseed = 1\n[plant]\npayload = -0.2\n", &["field `plant.payload`", "m3"]),
        ("[study]\nseed = 1\n[sweep]\ndetector.h = 3\n", &["field `sweep.detector.h`", "list of values"]),
        ("[study]\nseed = 1\n[sweep]\ndetector.h = [1, 0]\n", &["detector.h = 0: field `detector.h`", "at least 1"]),
        ("[study]\nseed = 1\n[sweep]\nstudy.seed = [1, 2]\n", &["field `study`", "study-wide"]),
        (
            "[study]\nseed = 1\n[[case]]\nname = \"a\"\n[[case]]\nname = \"b\"\nstudy.common_random_numbers = false\n",
            &["field `study`", "common_random_numbers, deadline, stop and check_every are study-wide"],
        ),
        (
            "[study]\nseed = 1\n[[case]]\nname = \"a\"\n[[case]]\nname = \"b\"\nstudy.stop = \"when_answered\"\n",
            &["field `study`", "stop and check_every are study-wide"],
        ),
        ("[study]\nseed = 1\n[[case]]\nname = \"A\"\nfault.onset = -1.0\n", &["case \"A\": field `fault.onset`"]),
        ("[study\nseed = 1\n", &["field `(syntax)`", "line 1"]),
        ("[study]\nseed = 1\nepisode = 1e6\n", &["field `study.episode`", "at most 3600 s"]),
        (
            "[study]\nseed = 1\n[sweep]\ndetector.h = [1,2,3,4,5,6,7,8,9,10,11]\ndetector.lambda = [1,2,3,4,5,6,7,8,9,10,11]\n\
             noise.sigma = [0,1,2,3,4,5,6,7,8,9,10]\ncontroller.k1 = [1,2,3,4,5,6,7,8,9,10,11]\n\
             controller.k2 = [1,2,3,4,5,6,7,8,9,10,11]\ncontroller.kd = [1,2,3,4,5,6,7,8,9,10,11]\n",
            &["field `sweep`", "1771561 cells", "limit of 1000000"],
        ),
    ];
    for (text, wants) in cases {
        let msg = refused(text);
        assert!(msg.starts_with("test.toml: "), "{msg}");
        for want in *wants {
            assert!(msg.contains(want), "message {msg:?} lacks {want:?}");
        }
    }
}

#[test]
fn a_weights_file_of_the_wrong_shape_is_refused() {
    let dir = scratch("bad_weights");
    let good: serde_json::Value = serde_json::from_str(scara_mc::study::BUILTIN_ABSOLUTE).unwrap();
    let mut bad = good.clone();
    bad["net"]["outputs"] = 5.into();
    std::fs::write(dir.join("w.json"), bad.to_string()).unwrap();
    let mut short = good.clone();
    short["net"]["b1"].as_array_mut().unwrap().pop();
    std::fs::write(dir.join("short.json"), short.to_string()).unwrap();
    std::fs::write(dir.join("junk.json"), "{ not json").unwrap();
    let study =
        |w: &str| Study::from_text(&format!("[study]\nseed = 1\n[residual]\nweights = \"{w}\"\n"), "t.toml", &dir, "t");
    let msg = study("w.json").unwrap_err().to_string();
    assert!(msg.contains("field `residual.weights`") && msg.contains("needs 9 and 6"), "{msg}");
    let msg = study("short.json").unwrap_err().to_string();
    assert!(msg.contains("field `net.b1`: has 14 values, its shape needs 15"), "{msg}");
    let msg = study("junk.json").unwrap_err().to_string();
    assert!(msg.contains("junk.json"), "{msg}");
}

#[test]
fn every_shipped_study_loads() {
    for entry in std::fs::read_dir(repo().join("studies")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|x| x == "toml") && path.file_name().unwrap() != "training.toml" {
            let study = Study::load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert!(study.instance_count() > 0, "{}", path.display());
        }
    }
}

/// `residual.sigma_r = "at_noise"`: σ̂_r measured on validation runs of the
/// cell's own (a seed of their own) makes z unit-RMS on the study's runs,
/// which the noise-free σ̂_r of the weights file does not at σ = 1e-5; and
/// `run` warns about the cell that is off, naming both remedies.
#[test]
fn sigma_r_at_noise_gives_the_study_unit_z() {
    use scara_mc::engine::{Backend, Engine};
    use scara_mc::runner::{RunOptions, run_study};
    let text = r#"
[study]
seed = 77
replicates = 300
episode = 2.0
[noise]
sigma = 1e-5
[residual]
weights = "builtin:increment"
[controller]
switching = "never"
[sweep]
residual.sigma_r = ["noise_free", "at_noise"]
"#;
    let dir = scratch("sigma_at_noise");
    let path = dir.join("at_noise.toml");
    std::fs::write(&path, text).unwrap();
    let study = Study::load(&path).unwrap();
    let out = dir.join("out");
    let report =
        run_study(&study, &RunOptions { threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF64), &out) }).unwrap();
    let summary = scara_mc::results::table::read_parquet(&out.join("summary.parquet")).unwrap();
    let rms = |cell: usize| -> Vec<f64> {
        scara_mc::results::table::CHANNELS
            .iter()
            .map(|c| scara_mc::results::table::f64_column(&summary, &format!("z_rms_{c}")).unwrap()[cell].unwrap())
            .collect()
    };
    let (noise_free, at_noise) = (rms(0), rms(1));
    assert!(
        noise_free.iter().any(|&x| !(0.8..=1.25).contains(&x)),
        "the premise: noise-free σ̂_r is off at σ = 1e-5: {noise_free:?}"
    );
    assert!(at_noise.iter().all(|&x| (0.9..=1.1).contains(&x)), "unit RMS at noise: {at_noise:?}");
    let texts: Vec<String> = report.warnings.iter().map(|w| format!("cell {}: {}", w.cell, w.text)).collect();
    let warned: Vec<&str> = texts.iter().map(String::as_str).filter(|l| l.contains("not unit white noise")).collect();
    assert!(
        warned
            .iter()
            .any(|l| l.contains("residual.sigma_r=noise_free") && l.contains("set residual.sigma_r = \"at_noise\"")),
        "{warned:?}"
    );
    assert!(
        !warned.iter().any(|l| l.contains("residual.sigma_r=at_noise") && l.contains("set residual.sigma_r")),
        "{warned:?}"
    );
}

/// `Study::parse` simulates nothing: an `at_noise` or parallel-generator
/// cell keeps its net's σ̂_r and the study draws no instance until
/// `measure_sigma_r`, which gives what `Study::from_text` does; a study
/// that needs no measuring is ready as parsed.
#[test]
fn parsing_simulates_nothing_and_sigma_r_is_measured_as_a_step_of_its_own() {
    let text = "[study]\nseed = 5\nreplicates = 20\nepisode = 1.0\n[noise]\nsigma = 1e-5\n\
                [residual]\nweights = \"builtin:increment\"\n[sweep]\nresidual.sigma_r = [\"noise_free\", \"at_noise\"]\n";
    let dir = repo().join("studies");
    let parsed = Study::parse(text, "s.toml", &dir, "s").unwrap();
    assert!(parsed.sigma_r_pending);
    let net = parsed.cells[0].sigma_r();
    assert_eq!(parsed.cells[1].sigma_r(), net, "parsed, the at_noise cell has its net's σ̂_r");
    let drew = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| parsed.instance(0)));
    assert!(drew.is_err(), "a study whose σ̂_r is pending draws no instance");
    let measured = parsed.measure_sigma_r().unwrap();
    let loaded = Study::from_text(text, "s.toml", &dir, "s").unwrap();
    assert!(!measured.sigma_r_pending);
    assert_ne!(measured.cells[1].sigma_r(), net);
    assert_eq!(
        measured.cells.iter().map(|c| c.sigma_r()).collect::<Vec<_>>(),
        loaded.cells.iter().map(|c| c.sigma_r()).collect::<Vec<_>>()
    );
    assert_eq!(measured.instance(21), loaded.instance(21));
    let plain = Study::parse("[study]\nseed = 1\nepisode = 1.0\n", "p.toml", &dir, "p").unwrap();
    assert!(!plain.sigma_r_pending);
    plain.instance(0);
}

/// from the calibration.csv of an earlier study, matched on its group
/// fields (here noise.sigma), rule and h; refused, with the reason, where
/// the file has no row for the cell.
#[test]
fn a_calibration_is_carried_forward() {
    use scara_mc::engine::{Backend, Engine};
    use scara_mc::results::calibrate::{Target, calibrate};
    use scara_mc::runner::{RunOptions, run_study};
    let dir = scratch("carried_forward");
    // The null model's evaluation at two noise levels (σ only moves the plant:
    // z is drawn i.i.d.), so the calibration has a group field.
    let first = crate::null_model::NULL_EVALUATED
        .replace("replicates = 10000", "replicates = 1000")
        .replace("h = [1, 2, 3, 4]", "h = [1, 2]")
        + "[sweep]\nnoise.sigma = [0.0, 1e-6]\n";
    std::fs::write(dir.join("first.toml"), first).unwrap();
    let study = Study::load(&dir.join("first.toml")).unwrap();
    let out = dir.join("first");
    run_study(&study, &RunOptions { threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), &out) }).unwrap();
    calibrate(&out, &[Target::PerEpisode(0.05)], 0.95).unwrap();
    // The row the follow-up must find, read from the file itself.
    let text = std::fs::read_to_string(out.join("calibration.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let star: f64 = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .find(|r| r[col("h")] == "2" && r[col("noise.sigma")].parse::<f64>().unwrap() == 1e-6)
        .map(|r| r[col("lambda_star")].parse().unwrap())
        .unwrap();
    let follow = |h: u32, target: &str| {
        format!(
            "[study]\nseed = 6\nreplicates = 3\nepisode = 1.5\n[residual]\ngenerator = \"iid\"\n[noise]\nsigma = 1e-6\n\
             [detector]\nh = {h}\nlambda = {{ calibration = \"first/calibration.csv\", {target} }}\n"
        )
    };
    std::fs::write(dir.join("follow.toml"), follow(2, "target_fap = 0.05")).unwrap();
    let study = Study::load(&dir.join("follow.toml")).unwrap();
    assert_eq!(study.instance(0).detector.lambda, star);
    let refused_with = |h: u32, target: &str| {
        std::fs::write(dir.join("follow.toml"), follow(h, target)).unwrap();
        Study::load(&dir.join("follow.toml")).unwrap_err().to_string()
    };
    let e = refused_with(7, "target_fap = 0.05");
    assert!(
        e.contains("field `detector.lambda`") && e.contains("no row for this cell (threshold, h = 7, noise.sigma = "),
        "{e}"
    );
    let e = refused_with(2, "target_fa_per_hour = 3");
    assert!(e.contains("no row for the target fa_per_hour = 3; it holds fap = 0.05"), "{e}");
    let e = refused_with(2, "target_fap = 0.05, target_fa_per_hour = 3");
    assert!(e.contains("exactly one of"), "{e}");
}

#[test]
fn swept_draws_read_as_distributions() {
    use scara_mc::study::value_label;
    let t: toml::Table = toml::from_str(
        "x = [{ uniform = [0.4, 0.6] }, 0.3, { log_uniform = [0.001, 0.01] }]\ny = { one_of = [3.0, 5.0] }\nz = { calibration = \"c.csv\", target_fap = 0.1 }\nw = [0.5, 0.3]\n",
    )
    .unwrap();
    assert_eq!(value_label(&t["x"]), "[U(0.4, 0.6), 0.3, logU(0.001, 0.01)]");
    assert_eq!(value_label(&t["y"]), "one of [3, 5]", "numbers read as the tables print them");
    assert_eq!(value_label(&t["w"]), "[0.5, 0.3]", "a plain list reads as TOML");
    assert!(value_label(&t["z"]).contains("calibration"), "any other table reads as TOML");
}
