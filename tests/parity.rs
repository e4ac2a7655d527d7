//! The f32 lane-batched engine against the f64 reference (docs/MODEL.md §13).

use scara_mc::engine::lanes::run_batch as run_batch32;
use scara_mc::engine::reference::run_batch;
use scara_mc::model::instance::Outcome;
use scara_mc::study::Study;

use crate::repo;
use crate::support::rel;

/// Every fault type, noise, payload variation, every decision rule, both
/// control laws, both generators, every switching rule, friction,
/// disturbances (an offset alone too), torque limits, a start at rest and
/// several h.
pub const MIXED: &str = r#"
[study]
seed = 77
replicates = 10
# Independent cells: parity is judged per instance, on as many different
# plants, faults and noise sequences as the study holds.
common_random_numbers = false
[noise]
sigma = 2e-5
[plant]
payload = { uniform = [0.0, 0.05] }
[residual]
weights = "builtin:increment"
[detector]
classifier = "builtin:classifier"
lambda = 4.0
cusum_drift = 2.0
cusum_threshold = 30.0
[fault]
joints = { one_of = [1, 2, 3] }
onset = { uniform = [2.0, 8.0] }

[[case]]
name = "none"
fault.type = "none"
[[case]]
name = "bias"
fault.type = "bias"
fault.magnitude = { log_uniform = [1e-4, 1e-2] }
[[case]]
name = "drift"
fault.type = "drift"
fault.magnitude = { log_uniform = [1e-3, 1e-1] }
controller.switching = "either"
[[case]]
name = "stuck"
fault.type = "stuck"
controller.law = "sat"
controller.phi = 0.5
[[case]]
name = "noise"
fault.type = "noise"
fault.magnitude = { log_uniform = [1e-4, 1e-2] }
residual.generator = "parallel"
residual.window = 20
[[case]]
name = "loe"
fault.type = "loss_of_effectiveness"
fault.magnitude = { uniform = [0.1, 0.9] }
residual.weights = "builtin:absolute"
[[case]]
name = "plant"
fault.type = "bias"
fault.magnitude = { log_uniform = [1e-4, 1e-2] }
plant.friction = [0.05, 0.05, 0.5]
plant.disturbance_offset = [0.01, 0.0, 0.02]
plant.disturbance_amplitude = [0.02, 0.01, 0.0]
plant.disturbance_freq = [0.5, 1.0, 0.0]
controller.torque_limit = [0.5, 0.5, 2.0]
controller.switching = "tracking"
[[case]]
name = "offset"
fault.type = "drift"
fault.magnitude = { log_uniform = [1e-3, 1e-1] }
plant.disturbance_offset = [0.01, 0.0, 0.0]
trajectory.start = "rest"
controller.switching = "never"

[[case]]
name = "oracle"
fault.type = "bias"
fault.magnitude = { log_uniform = [1e-4, 1e-2] }
controller.switching = "oracle"
controller.oracle_delay = 0.3
[[case]]
name = "iid"
fault.type = "none"
residual.generator = "iid"
[[case]]
name = "arm"
fault.type = "bias"
fault.magnitude = { log_uniform = [1e-4, 1e-2] }
plant.link_lengths = [0.9, 0.75]
plant.com_distances = [0.4, 0.35]
plant.masses = [0.7, 0.4, 0.15]
plant.inertias = [0.03, 0.025, 0.04]
plant.gravity = 9.78
[[case]]
name = "drawn"
fault.type = "drift"
fault.magnitude = { log_uniform = [1e-3, 1e-1] }
plant.masses = [{ uniform = [0.4, 0.6] }, { uniform = [0.24, 0.36] }, { uniform = [0.08, 0.12] }]
plant.inertias = [{ uniform = [0.016, 0.024] }, 0.03, { log_uniform = [0.04, 0.06] }]
plant.link_lengths = [{ uniform = [0.98, 1.02] }, 1.0]
plant.friction = { uniform = [0.0, 0.1] }
noise.sigma = [{ log_uniform = [1e-5, 4e-5] }, 2e-5, 2e-5]
controller.k2 = [{ one_of = [5.0, 7.0] }, 6.1, 6.1]
controller.kd = { uniform = [1.5, 2.3] }
controller.phi = { uniform = [0.04, 0.06] }
[[case]]
name = "waypoints"
fault.type = "bias"
fault.magnitude = { log_uniform = [1e-4, 1e-2] }
trajectory.kind = "waypoints"
trajectory.waypoints = [[1.2, 0.5, 0.3], [0.7, 1.1, 0.2], [1.4, -0.2, 0.4]]
trajectory.segment_time = 0.7
trajectory.dwell = 0.3

[sweep]
detector.rule = ["threshold", "cusum", "classifier"]
detector.h = [1, 3]
"#;

pub fn mixed_study(replicates: u32) -> Study {
    let text = MIXED.replace("replicates = 10", &format!("replicates = {replicates}"));
    Study::from_text(&text, "mixed.toml", &repo().join("studies"), "mixed").unwrap()
}

/// The largest relative difference over an instance's error and torque columns.
pub fn worst_column_difference(a: &Outcome, b: &Outcome) -> f64 {
    let mut w: f64 = 0.0;
    for j in 0..4 {
        w = w.max(rel(a.rms_err_pre[j], b.rms_err_pre[j]));
        w = w.max(rel(a.rms_err_post[j], b.rms_err_post[j]));
        w = w.max(rel(a.max_err_post[j], b.max_err_post[j]));
        w = w.max(rel(a.rms_meas_err_post[j], b.rms_meas_err_post[j]));
    }
    for j in 0..3 {
        w = w.max(rel(a.tau_rms[j], b.tau_rms[j]));
        w = w.max(rel(a.tau_peak[j], b.tau_peak[j]));
        w = w.max(rel(a.tau_tv[j], b.tau_tv[j]));
    }
    w
}

/// Per-instance agreement: the counts the docs/MODEL.md §13 rules are stated in.
pub struct Agreement {
    pub n: usize,
    pub alarm_same: usize,
    pub columns_within_1pct: usize,
}

pub fn agreement(a: &[Outcome], b: &[Outcome]) -> Agreement {
    assert_eq!(a.len(), b.len());
    let mut r = Agreement { n: a.len(), alarm_same: 0, columns_within_1pct: 0 };
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.index, y.index);
        if x.alarm_step == y.alarm_step && x.isolated_joint == y.isolated_joint {
            r.alarm_same += 1;
        }
        if worst_column_difference(x, y) <= 1e-2 {
            r.columns_within_1pct += 1;
        }
    }
    r
}

/// Means with a 95 % interval half-width of the task-space post-fault error.
fn mean_ci(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    (m, 1.96 * sd / n.sqrt())
}

/// The f32 engine's outcomes `fast` against the f64 `reference` on one
/// study, as MODEL.md §13 states it: alarm step and joint identical for at
/// least 99 % of instances, every column within 1 % for at least
/// `column_share` of them, and the false-alarm and detection rates and the
/// mean post-fault error of each inside the other's 95 % interval.
pub fn assert_f32_agrees(label: &str, reference: &[Outcome], fast: &[Outcome], column_share: f64) {
    let a = agreement(reference, fast);
    eprintln!(
        "f32 vs f64 {label} on {} instances: alarm step and joint identical for {}, every column within 1 % for {}",
        a.n, a.alarm_same, a.columns_within_1pct
    );
    assert!(a.alarm_same as f64 >= 0.99 * a.n as f64, "alarm agreement {}/{}", a.alarm_same, a.n);
    assert!(
        a.columns_within_1pct as f64 >= column_share * a.n as f64,
        "column agreement {}/{}",
        a.columns_within_1pct,
        a.n
    );
    let rate = |o: &[Outcome], f: fn(&Outcome) -> bool| o.iter().filter(|x| f(x)).count() as f64;
    let n = reference.len() as f64;
    for f in [|o: &Outcome| o.false_alarm, |o: &Outcome| o.detected] {
        let (lo, hi) = scara_mc::results::stats::clopper_pearson(rate(reference, f), n, 0.95);
        let p = rate(fast, f) / n;
        assert!(lo <= p && p <= hi, "{p} outside [{lo}, {hi}]");
    }
    let errs = |o: &[Outcome]| o.iter().filter_map(|x| x.rms_err_post[3]).collect::<Vec<f64>>();
    let (m64, half) = mean_ci(&errs(reference));
    let (m32, _) = mean_ci(&errs(fast));
    assert!((m64 - m32).abs() <= half, "mean post error {m32} vs {m64} ± {half}");
}

#[test]
fn f32_engine_agrees_with_the_f64_reference() {
    let study = mixed_study(10);
    let instances = study.instances();
    let reference = run_batch(&instances, &study.context, &|_| {});
    let fast = run_batch32(&instances, &study.context, &|_| {});
    assert_f32_agrees("at 10 ms", &reference, &fast, 0.99);
}

#[test]
fn f32_engine_does_not_depend_on_block_composition() {
    let study = mixed_study(3);
    let instances = study.instances();
    let whole = run_batch32(&instances, &study.context, &|_| {});
    let mut pieces = Vec::new();
    for chunk in instances.chunks(37) {
        pieces.extend(run_batch32(chunk, &study.context, &|_| {}));
    }
    assert_eq!(whole, pieces);
}

/// Every instruction set the CPU runs (AVX-512, AVX2, the portable code)
/// gives the same bits on the same blocks, one-pass alarms included: a
/// machine with AVX-512 also exercises the AVX2 path most users' processors
/// take. It says which it compared, so a log shows what a machine covered.
#[test]
fn every_instruction_set_gives_the_same_bits() {
    use scara_mc::engine::lanes::{Isa, run_on};
    use scara_mc::engine::tables::Tables32;
    let study = crate::evaluate::mixed_with(2);
    let tables = Tables32::new(&study.context);
    let instances = study.instances();
    let isas = Isa::supported();
    eprintln!("instruction sets compared: {:?}", isas);
    assert!(isas.contains(&Isa::Portable));
    let best = run_on(isas[0], &instances, &tables, &|_| {});
    assert!(best.iter().any(|o| o.evaluated.iter().any(|a| a.get().is_some())), "some settings alarm");
    for &isa in &isas[1..] {
        let other = run_on(isa, &instances, &tables, &|_| {});
        assert_eq!(best, other, "{isa:?} differs from {:?}", isas[0]);
    }
}

/// Without false alarms the controller stays on K1 and chatters less: the
/// two engines then agree more tightly still.
#[test]
fn f32_engine_agrees_in_the_quiet_regime() {
    let text =
        MIXED.replace("lambda = 4.0", "lambda = 40.0").replace("cusum_threshold = 30.0", "cusum_threshold = 3000.0");
    let study = Study::from_text(&text, "mixed.toml", &repo().join("studies"), "mixed").unwrap();
    let instances = study.instances();
    let reference = run_batch(&instances, &study.context, &|_| {});
    let fast = run_batch32(&instances, &study.context, &|_| {});
    let a = agreement(&reference, &fast);
    let mut ws: Vec<f64> = reference.iter().zip(&fast).map(|(x, y)| worst_column_difference(x, y)).collect();
    ws.sort_by(f64::total_cmp);
    eprintln!(
        "quiet regime: alarms {}/{}, columns within 1 %: {}/{}; worst-column difference median {:.2e}, p90 {:.2e}",
        a.alarm_same,
        a.n,
        a.columns_within_1pct,
        a.n,
        ws[ws.len() / 2],
        ws[ws.len() * 9 / 10]
    );
    assert!(a.alarm_same as f64 >= 0.99 * a.n as f64);
    assert!(a.columns_within_1pct as f64 >= 0.99 * a.n as f64);
    // Typical instances agree to well under 1e-3 (a sign flip moves a column by percents).
    assert!(ws[ws.len() / 2] < 1e-3, "median {}", ws[ws.len() / 2]);
}

/// `run --precision f32` writes the same tables, and on the noise-free paper
/// study the two engines agree on every alarm and to 1e-3 on every error.
#[test]
fn a_study_runs_end_to_end_on_the_f32_engine() {
    use scara_mc::engine::{Backend, Engine};
    use scara_mc::runner::{RunOptions, run_study};
    let study = Study::load(&repo().join("studies/paper_variants.toml")).unwrap();
    let dir = crate::scratch("f32_run");
    let opts = RunOptions { threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), dir.clone()) };
    run_study(&study, &opts).unwrap();
    let meta = std::fs::read_to_string(dir.join("run.json")).unwrap();
    assert!(meta.contains("\"backend\": \"cpu-f32\""), "{meta}");
    let runs = scara_mc::results::table::read_parquet(&dir.join("runs.parquet")).unwrap();
    assert_eq!(runs.height(), study.instance_count());
    let instances = study.instances();
    let a = run_batch(&instances, &study.context, &|_| {});
    let b = run_batch32(&instances, &study.context, &|_| {});
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.alarm_step, x.isolated_joint), (y.alarm_step, y.isolated_joint));
        assert!(worst_column_difference(x, y) < 1e-3, "instance {}: {}", x.index, worst_column_difference(x, y));
    }
}

fn quantile_interval(xs: &mut [f64], q: f64) -> (f64, f64) {
    xs.sort_by(f64::total_cmp);
    let n = xs.len() as f64;
    let half = 1.96 * (n * q * (1.0 - q)).sqrt();
    let lo = ((n * q - half).floor().max(0.0) as usize).min(xs.len() - 1);
    let hi = ((n * q + half).ceil() as usize).min(xs.len() - 1);
    (xs[lo], xs[hi])
}

fn quantile(xs: &mut [f64], q: f64) -> f64 {
    xs.sort_by(f64::total_cmp);
    let pos = q * (xs.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos.fract());
    if i + 1 < xs.len() { xs[i] * (1.0 - f) + xs[i + 1] * f } else { xs[i] }
}

/// Reads one value of an outcome.
type Pick<'a, T> = &'a dyn Fn(&Outcome) -> T;

/// Every docs/MODEL.md §11 aggregate of `b` lies in the 95 % interval of the same aggregate
/// of `a`: Clopper–Pearson for rates, normal for means, order statistics for the
/// median and p95, Poisson for false alarms per hour.
pub fn aggregates_agree(label: &str, a: &[&Outcome], b: &[&Outcome]) {
    let n = a.len() as f64;
    let count = |o: &[&Outcome], f: &dyn Fn(&Outcome) -> bool| o.iter().filter(|x| f(x)).count() as f64;
    let rates: [(&str, Pick<bool>); 3] = [
        ("false alarm", &|o| o.false_alarm),
        ("detected", &|o| o.detected),
        ("isolated", &|o| o.isolation_correct == Some(true)),
    ];
    for (name, f) in rates {
        let (lo, hi) = scara_mc::results::stats::clopper_pearson(count(a, f), n, 0.95);
        let p = count(b, f) / n;
        assert!(lo <= p && p <= hi, "{label}: {name} rate {p} outside [{lo}, {hi}]");
    }
    let hours = |o: &[&Outcome]| o.iter().map(|x| x.fault_free_exposure).sum::<f64>() / 3600.0;
    let fa = count(a, &|o| o.false_alarm);
    let per_hour = |o: &[&Outcome]| count(o, &|x| x.false_alarm) / hours(o).max(1e-12);
    let half = 1.96 * fa.sqrt().max(1.0) / hours(a).max(1e-12);
    assert!(
        (per_hour(a) - per_hour(b)).abs() <= half,
        "{label}: false alarms per hour {} vs {} ± {half}",
        per_hour(b),
        per_hour(a)
    );
    let columns: [(&str, Pick<Option<f64>>); 8] = [
        ("detection_delay", &|o| o.detection_delay),
        ("rms_err_pre_xyz", &|o| o.rms_err_pre[3]),
        ("rms_err_post_xyz", &|o| o.rms_err_post[3]),
        ("max_err_post_xyz", &|o| o.max_err_post[3]),
        ("rms_meas_err_post_xyz", &|o| o.rms_meas_err_post[3]),
        ("tau_rms_q1", &|o| o.tau_rms[0]),
        ("tau_peak_q2", &|o| o.tau_peak[1]),
        ("tau_tv_q1", &|o| o.tau_tv[0]),
    ];
    for (name, f) in columns {
        let mut xa: Vec<f64> = a.iter().filter_map(|o| f(o)).collect();
        let mut xb: Vec<f64> = b.iter().filter_map(|o| f(o)).collect();
        if xa.len() < 10 || xb.is_empty() {
            continue;
        }
        let m = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
        let (ma, mb) = (m(&xa), m(&xb));
        let sd = (xa.iter().map(|x| (x - ma).powi(2)).sum::<f64>() / (xa.len() - 1) as f64).sqrt();
        let half = 1.96 * sd / (xa.len() as f64).sqrt();
        assert!((ma - mb).abs() <= half.max(1e-12 * ma.abs()), "{label}: mean {name} {mb} vs {ma} ± {half}");
        for q in [0.5, 0.95] {
            let (lo, hi) = quantile_interval(&mut xa, q);
            let v = quantile(&mut xb, q);
            assert!(lo <= v && v <= hi, "{label}: q{q} of {name} {v} outside [{lo}, {hi}]");
        }
    }
}
