//! One-pass detector evaluation (docs/MODEL.md §7): the first alarm of
//! every evaluated setting equals that of a separate run with that setting
//! and switching `detector`, to the step and the joint (the channel too on
//! f64), on each engine.

use rayon::prelude::*;
use scara_mc::engine::lanes::run_batch as run_batch32;
use scara_mc::engine::reference::{self as sim, run_batch};
use scara_mc::model::controller::SwitchRule;
use scara_mc::model::detector::{Rule, channel_joint};
use scara_mc::model::evaluate::EvalGrid;
use scara_mc::model::instance::{Instance, Outcome};
use scara_mc::study::Study;

use crate::repo;
use crate::support::TestEngine;

/// Every fault type, both residual generators, the three rules; 36 cells ×
/// 30 replicates = 1,080 instances that never switch.
pub(crate) const MIXED: &str = r#"
[study]
seed = 31
replicates = 30
episode = 3.0
[noise]
sigma = 1e-6
[plant]
payload = { uniform = [0.0, 0.005] }
[residual]
weights = "builtin:increment"
window = 25
[controller]
switching = "never"
[detector]
classifier = "builtin:classifier"
[fault]
joints = { one_of = [1, 2, 3] }
onset = { uniform = [1.0, 2.0] }
[[case]]
fault.type = "none"
[[case]]
fault.type = "bias"
fault.magnitude = { log_uniform = [1e-5, 1e-2] }
[[case]]
fault.type = "drift"
fault.magnitude = { log_uniform = [1e-4, 1e-1] }
[[case]]
fault.type = "stuck"
[[case]]
fault.type = "noise"
fault.magnitude = { log_uniform = [1e-6, 1e-3] }
[[case]]
fault.type = "loss_of_effectiveness"
fault.magnitude = { uniform = [0.2, 0.9] }
[sweep]
residual.generator = ["series_parallel", "parallel"]
detector.rule = ["threshold", "classifier", "cusum"]
[evaluate]
h = [1, 2, 3, 5, 8]
lambda = [2.5, 3.0, 4.0, 6.0, 10.0]
cusum_threshold = [2.0, 5.0, 10.0, 30.0]
"#;

fn mixed() -> Study {
    mixed_with(30)
}

/// The mixed one-pass study with `replicates` per cell.
pub fn mixed_with(replicates: u32) -> Study {
    let text = MIXED.replace("replicates = 30", &format!("replicates = {replicates}"));
    Study::from_text(&text, "mixed-evaluate.toml", &repo().join("studies"), "mixed-evaluate").unwrap()
}

/// The separate run of setting `i`: the same instance, that detector
/// setting, switching on its alarm.
fn separate(grid: &EvalGrid, inst: &Instance, i: usize) -> Instance {
    let s = grid.setting(inst.detector.rule, i);
    let mut sep = *inst;
    sep.gains.switching = SwitchRule::Detector;
    sep.detector.h = s.h.unwrap_or(sep.detector.h);
    sep.detector.lambda = s.lambda.unwrap_or(sep.detector.lambda);
    sep.detector.cusum_threshold = s.cusum_threshold.unwrap_or(sep.detector.cusum_threshold);
    sep
}

/// The channel that fired at a separate run's alarm step, from its decision
/// rule's state there: the lowest one over the threshold (threshold, CUSUM),
/// the class (classifier).
fn fired_channel(inst: &Instance, state: &[f64; 6], joint: u32) -> u8 {
    let d = &inst.detector;
    match d.rule {
        Rule::Threshold => (0..6).find(|&j| state[j] >= d.h as f64).expect("a channel reached h") as u8,
        Rule::Cusum => (0..6).find(|&j| state[j] > d.cusum_threshold).expect("a channel is over H") as u8,
        Rule::Classifier => joint as u8,
    }
}

/// A separate run's alarm for (instance, setting): (step, joint, channel if known).
type SeparateAlarm = (usize, usize, Option<(u32, u32, Option<u8>)>);

struct Tally {
    compared: usize,
    alarmed: usize,
}

/// Compares every (instance, setting) of `one_pass` with `separate`'s alarm
/// (step, joint and, when known, channel).
fn compare(study: &Study, instances: &[Instance], one_pass: &[Outcome], separate: &[SeparateAlarm]) -> Tally {
    let grid = study.context.evaluate.as_ref().unwrap();
    let mut tally = Tally { compared: 0, alarmed: 0 };
    for &(n, i, alarm) in separate {
        let inst = &instances[n];
        let got = one_pass[n].evaluated[i].get();
        let what = format!(
            "instance {} cell {} setting {:?}",
            inst.index,
            study.cell_label(inst.cell as usize),
            grid.setting(inst.detector.rule, i)
        );
        assert_eq!(got.map(|a| a.0), alarm.map(|a| a.0), "alarm step, {what}");
        if let (Some((_, ch)), Some((_, joint, channel))) = (got, alarm) {
            let named = if inst.detector.rule == Rule::Classifier { ch as u32 } else { channel_joint(ch as usize) };
            assert_eq!(named, joint, "isolated joint, {what}");
            if let Some(c) = channel {
                assert_eq!(ch, c, "channel, {what}");
            }
            tally.alarmed += 1;
        }
        tally.compared += 1;
    }
    tally
}

fn pairs(study: &Study, instances: &[Instance]) -> Vec<(usize, usize)> {
    let grid = study.context.evaluate.as_ref().unwrap();
    (0..instances.len()).flat_map(|n| (0..grid.len(instances[n].detector.rule)).map(move |i| (n, i))).collect()
}

/// A meaningful comparison: thousands of settings, both alarmed and quiet ones.
fn check_coverage(t: &Tally) {
    eprintln!("{} (instance, setting) pairs compared, {} of them alarmed", t.compared, t.alarmed);
    assert!(t.compared >= 10_000, "{} settings compared", t.compared);
    assert!(t.alarmed * 5 >= t.compared && t.alarmed * 5 <= 4 * t.compared, "{} of {} alarmed", t.alarmed, t.compared);
}

/// Every (instance, setting)'s first alarm in one pass equals its separate
/// run's, to the step and the joint, and on f64 (whose step observer shows
/// which channel fired) to the channel.
fn one_pass_equals_separate_runs(engine: &TestEngine) {
    let study = mixed();
    let ctx = &study.context;
    let grid = ctx.evaluate.as_ref().unwrap();
    let instances = study.instances();
    assert!(instances.len() >= 1000);
    let one_pass = engine.run(&instances, ctx);
    let separate = match engine {
        TestEngine::F64 => observed_separate_runs(&study, grid, &instances),
        _ => separate_runs(&study, grid, &instances, |x| engine.run(x, ctx)),
    };
    let t = compare(&study, &instances, &one_pass, &separate);
    check_coverage(&t);
}
crate::engine_tests!(one_pass_equals_separate_runs);

/// Every (instance, setting)'s separate run on the f64 engine, with the
/// channel that fired read off its step observer.
fn observed_separate_runs(study: &Study, grid: &EvalGrid, instances: &[Instance]) -> Vec<SeparateAlarm> {
    let ctx = &study.context;
    pairs(study, instances)
        .into_par_iter()
        .map(|(n, i)| {
            let sep = separate(grid, &instances[n], i);
            let mut channel = None;
            let o = sim::simulate(
                &sep,
                ctx,
                Some(&mut |r: &sim::StepRecord| {
                    if let Some(a) = r.alarm {
                        channel = Some(fired_channel(&sep, &r.detector_state, a.joint));
                    }
                }),
            );
            (n, i, o.alarm_step.map(|k| (k, o.isolated_joint.unwrap(), channel)))
        })
        .collect()
}

/// Every (instance, setting)'s separate run on an engine that reports the
/// alarm step and joint (not the channel).
fn separate_runs(
    study: &Study,
    grid: &EvalGrid,
    instances: &[Instance],
    run: impl Fn(&[Instance]) -> Vec<Outcome>,
) -> Vec<SeparateAlarm> {
    let todo = pairs(study, instances);
    let seps: Vec<Instance> = todo.iter().map(|&(n, i)| separate(grid, &instances[n], i)).collect();
    let outs = run(&seps);
    todo.iter()
        .zip(&outs)
        .map(|(&(n, i), o)| (n, i, o.alarm_step.map(|k| (k, o.isolated_joint.unwrap(), None))))
        .collect()
}

/// Evaluating settings changes nothing else: every outcome column of a run
/// with `[evaluate]` equals that of the same run without it.
#[test]
fn evaluation_leaves_the_run_itself_alone() {
    let study = mixed();
    let mut plain = study.clone();
    plain.context.evaluate = None;
    let instances = study.instances();
    let a = run_batch(&instances, &study.context, &|_| {});
    let b = run_batch(&instances, &plain.context, &|_| {});
    for (x, y) in a.iter().zip(&b) {
        let mut x = x.clone();
        x.evaluated.clear();
        assert_eq!(&x, y);
    }
}

/// The GPU's one pass agrees with the f32 CPU engine's (the same arithmetic)
/// and batching changes nothing; its equality with its own separate runs is
/// `one_pass_equals_separate_runs::on_the_gpu`.
#[test]
fn the_one_pass_agrees_with_the_f32_engine_and_any_batching_on_the_gpu() {
    let mut gpu = crate::gpu::open_gpu();
    let study = mixed();
    let ctx = &study.context;
    let instances = study.instances();
    let one_pass = gpu.run(&instances, ctx, &|_| {}).unwrap().outcomes;
    let compared = pairs(&study, &instances).len();
    // Against the f32 CPU engine (the same arithmetic; a rare rounding flip
    // may move an alarm): at least 99 % of the settings agree.
    let cpu = run_batch32(&instances, ctx, &|_| {});
    let same: usize = cpu
        .iter()
        .zip(&one_pass)
        .map(|(a, b)| a.evaluated.iter().zip(&b.evaluated).filter(|(x, y)| x == y).count())
        .sum();
    assert!(same * 100 >= 99 * compared, "GPU and CPU f32 one-pass alarms agree on {same} of {compared}");
    // The residual consistency columns too (to f32 rounding, for 99 % of runs).
    let close = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => (a - b).abs() <= 1e-3 * a.abs().max(1.0),
        (a, b) => a.is_none() && b.is_none(),
    };
    let agree = cpu
        .iter()
        .zip(&one_pass)
        .filter(|(a, b)| {
            a.z_steps == b.z_steps && (0..6).all(|c| close(a.z_rms[c], b.z_rms[c]) && close(a.z_lag1[c], b.z_lag1[c]))
        })
        .count();
    assert!(agree * 100 >= 99 * cpu.len(), "consistency columns agree on {agree} of {} runs", cpu.len());
    gpu.batch_limit = 64;
    gpu.dispatch_seconds = 1e-3;
    let cut = gpu.run(&instances, ctx, &|_| {}).unwrap().outcomes;
    assert_eq!(cut, one_pass);
}

/// The detection table, streamed from integer tallies chunk by chunk,
/// equals the summary's statistics recomputed directly from alarms.parquet,
/// runs.parquet and the study's instances (every (instance, setting) row at
/// once, through the runs-based `detection_stats`), with the delays on the
/// step grid, (k_a − k_f) t_s, as docs/MODEL.md §11.4 defines them. Chunks
/// of 50 split cells, so the merge across chunks is exercised.
#[test]
fn the_streamed_detection_table_equals_a_direct_computation() {
    use crate::direct::detection_stats;
    use polars::prelude::*;
    use scara_mc::engine::{Backend, Engine};
    use scara_mc::model::detector::Alarm;
    use scara_mc::model::faults::FaultKind;
    use scara_mc::model::instance::{AlarmMeaning, alarm_within_deadline};
    use scara_mc::results::table::read_parquet;
    use scara_mc::runner::{RunOptions, run_study};
    let dir = crate::scratch("evaluate_direct");
    let path = dir.join("study.toml");
    std::fs::write(&path, MIXED.replace("replicates = 30", "replicates = 60")).unwrap();
    let study = Study::load(&path).unwrap();
    let out = dir.join("out");
    let opts = RunOptions { chunk: Some(50), threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), &out) };
    run_study(&study, &opts).unwrap();
    assert!(!out.join("parts").exists(), "a fresh run keeps no parts");
    // One chunk of all 2,160 instances, counted in pieces of 2,048 on the
    // pool: the same table, byte for byte.
    let one = dir.join("one_chunk");
    run_study(&study, &RunOptions { chunk: Some(5000), out: one.clone(), ..opts.clone() }).unwrap();
    for f in ["detection.csv", "summary.csv"] {
        assert!(std::fs::read(out.join(f)).unwrap() == std::fs::read(one.join(f)).unwrap(), "{f} depends on chunking");
    }
    let alarms = read_parquet(&out.join("alarms.parquet")).unwrap();
    let runs = read_parquet(&out.join("runs.parquet")).unwrap();
    let diverged_step: Vec<Option<u32>> = runs.column("diverged_step").unwrap().u32().unwrap().iter().collect();
    let (ts, steps) = (study.context.ts, study.context.steps);
    let u32s = |name: &str| -> Vec<Option<u32>> { alarms.column(name).unwrap().u32().unwrap().iter().collect() };
    let (index, step, joint) = (u32s("index"), u32s("alarm_step"), u32s("isolated_joint"));
    let n = alarms.height();
    let (mut fa, mut det, mut delay, mut iso, mut in_time, mut exposure, mut faulty, mut div) =
        (vec![], vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    for r in 0..n {
        let inst = study.instance(index[r].unwrap());
        let f = inst.fault;
        let alarm = step[r].map(|k| Alarm { step: k, joint: joint[r].unwrap() });
        let m = AlarmMeaning::of(&f, alarm, ts);
        let has_fault = f.kind != FaultKind::None;
        let end_of_run = diverged_step[inst.index as usize].unwrap_or(steps);
        let watch = if has_fault { f.onset_step } else { steps }.min(end_of_run);
        let end = step[r].map_or(watch, |k| watch.min(k + 1));
        fa.push(m.false_alarm);
        det.push(m.detected);
        delay.push(step[r].filter(|_| m.detected).map(|k| (k - f.onset_step) as f64 * ts));
        iso.push(m.isolation_correct);
        in_time.push(alarm_within_deadline(&f, step[r], ts, study.deadline));
        exposure.push(end.saturating_sub(inst.detector.arm_step.max(1)) as f64 * ts);
        faulty.push(has_fault);
        div.push(diverged_step[inst.index as usize].is_some());
    }
    let mut rows = alarms.select(["cell", "h", "lambda", "cusum_threshold"]).unwrap();
    for c in [
        Column::new("false_alarm".into(), fa),
        Column::new("detected".into(), det),
        Column::new("detection_delay".into(), delay),
        Column::new("isolation_correct".into(), iso),
        Column::new("alarm_within_deadline".into(), in_time),
        Column::new("fault_free_exposure".into(), exposure),
        Column::new("faulty".into(), faulty),
        Column::new("diverged".into(), div),
    ] {
        rows.with_column(c).unwrap();
    }
    let keys = ["cell", "h", "lambda", "cusum_threshold"];
    let direct = detection_stats(rows.lazy(), &keys, false, vec![], col("faulty"), vec![]).unwrap();
    let streamed = read_parquet(&out.join("detection.parquet")).unwrap();
    assert_eq!(direct.height(), streamed.height());
    let mut compared = 0;
    for name in direct.get_column_names() {
        let (a, b) = (direct.column(name).unwrap(), streamed.column(name).unwrap());
        assert_eq!(a.null_count(), b.null_count(), "{name}: nulls");
        let (a, b) = (a.cast(&DataType::Float64).unwrap(), b.cast(&DataType::Float64).unwrap());
        for (i, (x, y)) in a.f64().unwrap().iter().zip(b.f64().unwrap().iter()).enumerate() {
            let ok = match (x, y) {
                (Some(x), Some(y)) => (x - y).abs() <= 1e-9 * x.abs().max(1e-9),
                (x, y) => x.is_none() && y.is_none(),
            };
            assert!(ok, "{name} row {i}: direct {x:?}, streamed {y:?}");
            compared += x.is_some() as usize;
        }
    }
    assert!(compared > 10_000, "{compared} values compared");
    let detected: u32 = streamed.column("n_detected").unwrap().u32().unwrap().sum().unwrap();
    assert!(detected > 1000, "delays are compared on {detected} detections");
}

/// A cell's summary row and its detection-table row at the cell's own
/// setting (h = 3, λ = 5, which the grid then holds) come from the same
/// counts by two routes, the runs' own alarm and exposure as the engine
/// counted them, and the one pass's: every detection column is equal, bit
/// for bit, on every threshold cell.
#[test]
fn a_cells_summary_row_equals_its_detection_row_at_its_own_setting() {
    use polars::prelude::*;
    use scara_mc::engine::{Backend, Engine};
    use scara_mc::results::table::read_parquet;
    use scara_mc::runner::{RunOptions, run_study};
    let dir = crate::scratch("evaluate_own_setting");
    let path = dir.join("study.toml");
    let text = MIXED
        .replace("replicates = 30", "replicates = 20")
        .replace("lambda = [2.5, 3.0, 4.0,", "lambda = [2.5, 3.0, 4.0, 5.0,");
    std::fs::write(&path, text).unwrap();
    let study = Study::load(&path).unwrap();
    let out = dir.join("out");
    let opts = RunOptions { chunk: Some(70), threads: 2, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), &out) };
    run_study(&study, &opts).unwrap();
    let summary = read_parquet(&out.join("summary.parquet")).unwrap();
    let detection = read_parquet(&out.join("detection.parquet")).unwrap();
    let own = detection
        .lazy()
        .filter(col("rule").eq(lit("threshold")).and(col("h").eq(lit(3u32))).and(col("lambda").eq(lit(5.0))))
        .collect()
        .unwrap();
    let threshold = summary.lazy().filter(col("rule").eq(lit("threshold"))).collect().unwrap();
    assert!(own.height() >= 10 && own.height() == threshold.height(), "{} cells", own.height());
    let columns = [
        "n_runs",
        "n_false_alarm",
        "false_alarm_prob_hi",
        "false_alarms_per_hour",
        "fa_km_median_s",
        "hazard_constant_p",
        "detection_prob",
        "n_alarm_within_deadline",
        "fault_free_exposure_hours",
        "delay_mean",
        "delay_mean_lo",
        "delay_median",
        "delay_p95_hi",
        "isolation_accuracy",
        "excess_detection_prob",
    ];
    let mut values = 0;
    for name in columns {
        let (a, b) = (own.column(name).unwrap(), threshold.column(name).unwrap());
        let (a, b) = (a.cast(&DataType::Float64).unwrap(), b.cast(&DataType::Float64).unwrap());
        let (a, b): (Vec<_>, Vec<_>) = (a.f64().unwrap().iter().collect(), b.f64().unwrap().iter().collect());
        assert_eq!(
            a.iter().map(|v| v.map(f64::to_bits)).collect::<Vec<_>>(),
            b.iter().map(|v| v.map(f64::to_bits)).collect::<Vec<_>>(),
            "{name}"
        );
        values += a.iter().flatten().count();
    }
    assert!(values > 100, "{values} values compared");
}

/// A one-pass run interrupted and resumed, `aggregate` of it, and two
/// shards merged write the same alarm and detection files as an
/// uninterrupted run; a done chunk whose alarm part is missing is computed
/// again; without alarm rows the tables are the same and resume too.
#[test]
fn a_resumed_one_pass_run_writes_the_same_bytes() {
    use scara_mc::engine::{Backend, Engine};
    use scara_mc::results::folder::PartKind;
    use scara_mc::runner::{RunOptions, run_study};
    let dir = crate::scratch("evaluate_resume");
    let path = dir.join("study.toml");
    std::fs::write(&path, MIXED.replace("replicates = 30", "replicates = 4")).unwrap();
    let study = Study::load(&path).unwrap();
    let opts = |out: &std::path::Path| RunOptions {
        chunk: Some(20),
        threads: 2,
        ..RunOptions::new(Backend::Cpu(Engine::CpuF32), out)
    };
    let (whole, cut) = (dir.join("whole"), dir.join("cut"));
    run_study(&study, &opts(&whole)).unwrap();
    assert!(!whole.join("parts").exists(), "a fresh run keeps its parts inside its final files only");
    run_study(&study, &RunOptions { stop_after: Some(3), ..opts(&cut) }).unwrap_err();
    // The interrupted run's parts are inside its growing files; a resume
    // writes them out to parts/ first. One lost alarm part (a resumed run
    // killed again, say) is computed again.
    run_study(&study, &RunOptions { resume: true, stop_after: Some(0), ..opts(&cut) }).unwrap_err();
    std::fs::remove_file(PartKind::Alarms.path(&cut, 1)).unwrap();
    let report = run_study(&study, &RunOptions { resume: true, ..opts(&cut) }).unwrap();
    assert_eq!(report.instances, study.instance_count() - 40, "chunks 0 and 2 are kept, chunk 1 is redone");
    let same = |a: &std::path::Path, b: &std::path::Path, files: &[&str]| {
        for f in files {
            assert!(std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(), "{f} differs");
        }
    };
    let tables = ["runs.parquet", "summary.csv", "detection.parquet", "detection.csv"];
    same(&whole, &cut, &tables);
    same(&whole, &cut, &["alarms.parquet"]);
    // The resumed run's parts now lie in its final files alone (the tally
    // parts unlisted in runs.parquet, the alarm parts in alarms.parquet),
    // each where the manifest says: `aggregate` reads them there.
    assert!(!cut.join("parts").exists(), "the part files went once the final files held them");
    let from_cut = dir.join("from_cut");
    scara_mc::runner::aggregate_shards(std::slice::from_ref(&cut), &from_cut, false, false).unwrap();
    same(&whole, &from_cut, &tables);
    same(&whole, &from_cut, &["alarms.parquet"]);
    // `aggregate` of the whole run reads the parts inside its final files.
    let merged = dir.join("merged");
    scara_mc::runner::aggregate_shards(std::slice::from_ref(&whole), &merged, false, false).unwrap();
    same(&whole, &merged, &tables);
    same(&whole, &merged, &["alarms.parquet"]);
    // Two shards merged by `aggregate`: the same bytes again.
    let shards: Vec<std::path::PathBuf> = (1..=2u64).map(|k| dir.join(format!("shard{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        run_study(&study, &RunOptions { shard: (k as u64 + 1, 2), ..opts(d) }).unwrap();
    }
    let from_shards = dir.join("from_shards");
    scara_mc::runner::aggregate_shards(&shards, &from_shards, false, false).unwrap();
    same(&whole, &from_shards, &tables);
    same(&whole, &from_shards, &["alarms.parquet"]);
    // Without alarm rows: the same tables, no alarms.parquet.
    let quiet_path = dir.join("quiet.toml");
    std::fs::write(
        &quiet_path,
        std::fs::read_to_string(&path).unwrap().replace("[evaluate]", "[evaluate]\nalarms = false"),
    )
    .unwrap();
    let quiet = Study::load(&quiet_path).unwrap();
    assert!(!quiet.write_alarms);
    let (q_whole, q_cut) = (dir.join("quiet_whole"), dir.join("quiet_cut"));
    run_study(&quiet, &opts(&q_whole)).unwrap();
    assert!(!q_whole.join("alarms.parquet").exists() && !q_whole.join("parts").exists());
    same(&whole, &q_whole, &["summary.csv", "detection.parquet", "detection.csv"]);
    run_study(&quiet, &RunOptions { stop_after: Some(2), ..opts(&q_cut) }).unwrap_err();
    run_study(&quiet, &RunOptions { resume: true, ..opts(&q_cut) }).unwrap();
    same(&q_whole, &q_cut, &tables);
}
