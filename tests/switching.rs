//! Common random numbers and the `oracle` switching rule (docs/MODEL.md §2,
//! §5): paired cells meet the same plant, fault and noise, and the oracle is
//! exactly a detector that fires on the fault's onset step.

use scara_mc::engine::lanes::run_batch as run_batch32;
use scara_mc::engine::reference::{self as sim, StepRecord, run_batch};
use scara_mc::model::faults::first_step_at;
use scara_mc::model::instance::{Instance, Outcome};
use scara_mc::study::Study;

use crate::repo;

/// Noise, a payload draw, a bias on a drawn joint with a drawn magnitude and
/// onset; the cases differ only in the detector and the switching rule.
const PAIRED: &str = r#"
[study]
seed = 5
replicates = 12
episode = 6.0
[noise]
sigma = 1e-6
[plant]
payload = { uniform = [0.0, 0.002] }
[residual]
weights = "builtin:increment"
[detector]
h = 1
lambda = 6.0
[fault]
type = "bias"
joints = { one_of = [1, 2] }
magnitude = { log_uniform = [1e-3, 1e-2] }
onset = { uniform = [2.0, 4.0] }

[[case]]
name = "detector"
controller.switching = "detector"
[[case]]
name = "detector, lambda 9"
controller.switching = "detector"
detector.lambda = 9.0
[[case]]
name = "never"
controller.switching = "never"
[[case]]
name = "never, h 3"
controller.switching = "never"
detector.h = 3
[[case]]
name = "oracle"
controller.switching = "oracle"
[[case]]
name = "oracle, 0.25 s late"
controller.switching = "oracle"
controller.oracle_delay = 0.25
"#;

fn paired() -> Study {
    Study::from_text(PAIRED, "paired.toml", &repo().join("studies"), "paired").unwrap()
}

/// Instance `replicate` of case `case` (cells are cases here: no sweep).
fn of(study: &Study, case: u32, replicate: u32) -> Instance {
    study.instance(case * study.replicates + replicate)
}

fn traced(study: &Study, inst: &Instance) -> (Outcome, Vec<StepRecord>) {
    let mut rows = Vec::new();
    let out = sim::simulate(inst, &study.context, Some(&mut |r: &StepRecord| rows.push(*r)));
    (out, rows)
}

/// The plant-side numbers of one step, as bits.
fn bits(r: &StepRecord) -> Vec<u64> {
    let v = [r.truth.q, r.truth.qd, r.qm, r.qdm, r.tau];
    v.iter().flat_map(|x| x.iter().map(|y| y.to_bits())).collect()
}

fn columns(o: &Outcome) -> Vec<Option<u64>> {
    let mut v: Vec<Option<f64>> = Vec::new();
    for c in [&o.rms_err_pre, &o.rms_err_post, &o.max_err_post, &o.rms_meas_err_post] {
        v.extend(c.iter().copied());
    }
    for c in [&o.tau_rms, &o.tau_peak, &o.tau_tv] {
        v.extend(c.iter().copied());
    }
    v.into_iter().map(|x| x.map(f64::to_bits)).collect()
}

#[test]
fn common_random_numbers_give_every_cell_the_same_draws() {
    let study = paired();
    for r in 0..study.replicates {
        let a = of(&study, 0, r);
        for case in 1..6 {
            let b = of(&study, case, r);
            assert_eq!((a.rng_key, a.plant.payload, a.fault), (b.rng_key, b.plant.payload, b.fault), "replicate {r}");
        }
        // Replicates differ among themselves.
        assert_ne!(a.fault.onset, of(&study, 0, (r + 1) % study.replicates).fault.onset);
    }
    // Asked for independent cells, the same replicate draws anew per cell.
    let text = PAIRED.replace("replicates = 12", "replicates = 12\ncommon_random_numbers = false");
    let indep = Study::from_text(&text, "indep.toml", &repo().join("studies"), "indep").unwrap();
    assert_ne!(of(&indep, 0, 0).fault.onset, of(&indep, 1, 0).fault.onset);
    assert_eq!(of(&indep, 0, 0).rng_key, 0);
    assert_eq!(of(&indep, 1, 0).rng_key, indep.replicates);
}

#[test]
fn cells_that_differ_in_the_detector_share_the_trajectory_up_to_the_first_alarm() {
    let study = paired();
    let mut compared = 0;
    for r in 0..study.replicates {
        let (oa, ta) = traced(&study, &of(&study, 0, r));
        let (ob, tb) = traced(&study, &of(&study, 1, r));
        // Up to and including the earlier alarm's step the measurement and
        // the torque before the switch agree; the step of an alarm already
        // uses K2 in the cell that alarmed, so compare before it.
        let first = oa.alarm_step.unwrap_or(u32::MAX).min(ob.alarm_step.unwrap_or(u32::MAX));
        let upto = (first as usize).min(ta.len());
        assert!(upto > 200, "replicate {r}: compared {upto} steps");
        for k in 0..upto {
            assert_eq!(bits(&ta[k]), bits(&tb[k]), "replicate {r}, step {k}");
        }
        compared += upto;
    }
    // With switching `never` the detector cannot touch the plant: the whole
    // episode, and every error and torque column, are bit-identical.
    let cases: Vec<Instance> = (0..study.replicates).flat_map(|r| [of(&study, 2, r), of(&study, 3, r)]).collect();
    for engine in [run_batch, run_batch32] {
        let out = engine(&cases, &study.context, &|_| {});
        for pair in out.chunks(2) {
            assert_eq!(columns(&pair[0]), columns(&pair[1]), "instance {}", pair[0].index);
            assert_ne!(pair[0].alarm_step, None, "h = 1 at λ = 6 sees the onset");
        }
    }
    eprintln!("{compared} paired steps bit-identical before the first alarm");
}

#[test]
fn the_oracle_is_a_detector_that_fires_on_the_onset_step() {
    let study = paired();
    let ts = study.context.ts;
    let mut equal_to_detector = 0;
    for r in 0..study.replicates {
        let never = of(&study, 2, r);
        let oracle = of(&study, 4, r);
        let late = of(&study, 5, r);
        let k_f = oracle.fault.onset_step;
        assert_eq!(oracle.gains.oracle_step, Some(k_f));
        assert_eq!(late.gains.oracle_step, Some(first_step_at(late.fault.onset + 0.25, ts)));
        let (o_never, t_never) = traced(&study, &never);
        let (o_oracle, t_oracle) = traced(&study, &oracle);
        let (o_late, _) = traced(&study, &late);
        // Before k_f the oracle and never switching are the same run.
        for k in 0..k_f as usize {
            assert_eq!(bits(&t_never[k]), bits(&t_oracle[k]), "replicate {r}, step {k}");
        }
        assert_eq!(o_never.rms_err_pre, o_oracle.rms_err_pre);
        assert_eq!(o_never.switch_step, None);
        assert_eq!(o_oracle.switch_step, Some(k_f));
        assert_eq!(o_late.switch_step, late.gains.oracle_step);
        // Where the detector's first alarm falls on k_f, its run is the oracle's.
        let (o_det, _) = traced(&study, &of(&study, 0, r));
        if o_det.alarm_step == Some(k_f) {
            assert_eq!(columns(&o_det), columns(&o_oracle), "replicate {r}");
            assert_eq!(o_det.switch_step, o_oracle.switch_step);
            equal_to_detector += 1;
        }
    }
    assert!(equal_to_detector >= study.replicates / 2, "{equal_to_detector} detector runs alarmed on k_f");
    // A fault-free run never switches under the oracle.
    let text = PAIRED.replace("type = \"bias\"", "type = \"none\"");
    let clean = Study::from_text(&text, "clean.toml", &repo().join("studies"), "clean").unwrap();
    let o = traced(&clean, &of(&clean, 4, 0)).0;
    assert_eq!((clean.instance(4 * clean.replicates).gains.oracle_step, o.switch_step), (None, None));
}

/// The f32 engine switches on the very step the f64 one does.
#[test]
fn the_oracle_switches_on_the_same_step_in_every_engine() {
    let study = paired();
    let cases: Vec<Instance> = (0..study.replicates).flat_map(|r| [of(&study, 4, r), of(&study, 5, r)]).collect();
    let a = run_batch(&cases, &study.context, &|_| {});
    let b = run_batch32(&cases, &study.context, &|_| {});
    for ((x, y), inst) in a.iter().zip(&b).zip(&cases) {
        assert_eq!(x.switch_step, inst.gains.oracle_step);
        assert_eq!(y.switch_step, inst.gains.oracle_step);
    }
}

/// The regret figure's points are paired means: for each K2, the mean over
/// replicates of (oracle − never) in the RMS true error after the fault,
/// computed here directly from runs.parquet.
#[test]
fn the_regret_figure_is_the_paired_mean() {
    use scara_mc::results::table::{f64_column, read_parquet};
    let dir = crate::scratch("regret_figure");
    let text = r#"
[study]
seed = 3
replicates = 12
episode = 6.0
[noise]
sigma = 1e-6
[residual]
weights = "builtin:increment"
[fault]
type = "bias"
joints = { one_of = [1, 2] }
magnitude = { log_uniform = [1e-3, 1e-2] }
onset = { uniform = [2.0, 4.0] }
[sweep]
controller.switching = ["never", "oracle"]
controller.k2 = [3.0, 12.0]
"#;
    let (out, _) = crate::support::run_study_text(&dir, "s.toml", text);
    let runs = read_parquet(&out.join("runs.parquet")).unwrap();
    let col = |n: &str| f64_column(&runs, n).unwrap();
    let (k2, key, err) = (col("controller.k2"), col("rng_key"), col("rms_err_post_xyz"));
    let sw: Vec<String> =
        runs.column("controller.switching").unwrap().str().unwrap().iter().map(|s| s.unwrap().to_string()).collect();
    let figs = scara_mc::results::plots::figures(&out).unwrap();
    let fig = figs.iter().find(|f| f.name == "regret_vs_k2").expect("a regret figure");
    let line = fig.panels[0].lines.iter().find(|l| l.label.as_deref() == Some("oracle")).unwrap();
    assert_eq!(line.points.len(), 2);
    for &(g, mean) in &line.points {
        let mut d = Vec::new();
        for r in 0..runs.height() {
            if sw[r] == "oracle" && k2[r] == Some(g) {
                let base = (0..runs.height())
                    .find(|&b| sw[b] == "never" && k2[b] == Some(g) && key[b] == key[r])
                    .expect("a never run of the same replicate");
                d.push(1e3 * (err[r].unwrap() - err[base].unwrap()));
            }
        }
        assert_eq!(d.len(), 12);
        let direct = d.iter().sum::<f64>() / d.len() as f64;
        assert!((mean - direct).abs() < 1e-9 * direct.abs().max(1.0), "K2 = {g}: {mean} vs {direct}");
    }
}
