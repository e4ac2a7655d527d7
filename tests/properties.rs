//! Sanity properties of real study output (runs.parquet written by a run,
//! read back): at fixed λ, false alarms per hour do not increase with h and
//! (where false alarms do not compete with detections) the mean detection
//! delay does not decrease with h; detection probability does not decrease
//! with the fault magnitude. Each within its interval.

use std::collections::BTreeMap;

use scara_mc::engine::{Backend, Engine};
use scara_mc::runner::{RunOptions, run_study};
use scara_mc::study::Study;

/// A small h_tradeoff: series-parallel, two noise levels, fixed bias
/// magnitudes over three decades.
const STUDY: &str = r#"
[study]
seed = 4242
replicates = 60
[plant]
payload = { uniform = [0.0, 0.01] }
[residual]
weights = "builtin:increment"
[detector]
rule = "threshold"
[fault]
joints = { one_of = [1, 2, 3] }
onset = { uniform = [3.0, 7.0] }
[[case]]
name = "fault-free"
fault.type = "none"
[[case]]
name = "bias"
fault.type = "bias"
[sweep]
noise.sigma = [1e-6, 1e-5]
fault.magnitude = [1e-5, 1e-4, 1e-3, 1e-2]
detector.h = [1, 2, 3, 4, 6]
detector.lambda = [6.0, 8.0]
"#;

fn column(df: &polars::prelude::DataFrame, name: &str) -> Vec<Option<f64>> {
    scara_mc::results::table::f64_column(df, name).unwrap()
}

#[test]
fn study_output_obeys_the_detector_sanity_properties() {
    let dir = crate::scratch("properties");
    std::fs::write(dir.join("study.toml"), STUDY).unwrap();
    let study = Study::load(&dir.join("study.toml")).unwrap();
    let out = dir.join("out");
    let opts = RunOptions { threads: 0, ..RunOptions::new(Backend::Cpu(Engine::CpuF32), out.clone()) };
    run_study(&study, &opts).unwrap();
    let runs = scara_mc::results::table::read_parquet(&out.join("runs.parquet")).unwrap();
    let (sigma, h, lambda, mag) =
        (column(&runs, "noise.sigma"), column(&runs, "h"), column(&runs, "lambda"), column(&runs, "fault_magnitude"));
    let (fa, det, delay, exposure) = (
        column(&runs, "false_alarm"),
        column(&runs, "detected"),
        column(&runs, "detection_delay"),
        column(&runs, "fault_free_exposure"),
    );
    let kind: Vec<String> =
        { runs.column("fault_type").unwrap().str().unwrap().iter().map(|s| s.unwrap().to_string()).collect() };
    let key = |x: Option<f64>| (x.unwrap() * 1e9).round() as i64;

    // Per (σ, λ, h): false alarms and exposure (fault-free), delays (bias).
    #[derive(Default)]
    struct Acc {
        fa: f64,
        free: f64,
        hours: f64,
        delays: Vec<f64>,
    }
    let mut by_h: BTreeMap<(i64, i64, i64), Acc> = BTreeMap::new();
    // Per (σ, λ, h, magnitude): detected and n (bias).
    let mut power: BTreeMap<(i64, i64, i64, i64), (f64, f64)> = BTreeMap::new();
    for r in 0..runs.height() {
        let k = (key(sigma[r]), key(lambda[r]), key(h[r]));
        let a = by_h.entry(k).or_default();
        if kind[r] == "none" {
            a.fa += fa[r].unwrap();
            a.free += 1.0;
            a.hours += exposure[r].unwrap() / 3600.0;
        } else {
            if let Some(d) = delay[r] {
                a.delays.push(d);
            }
            let p = power.entry((k.0, k.1, k.2, key(mag[r]))).or_default();
            p.0 += det[r].unwrap();
            p.1 += 1.0;
        }
    }

    let (mut pairs, mut fa_seen, mut delay_pairs) = (0, 0, 0);
    let keys: Vec<(i64, i64, i64)> = by_h.keys().copied().collect();
    for w in keys.windows(2) {
        let (a, b) = (w[0], w[1]);
        if (a.0, a.1) != (b.0, b.1) {
            continue;
        }
        let (x, y) = (&by_h[&a], &by_h[&b]);
        // Poisson: rate(h2) ≤ rate(h1) + 1.96 σ of the difference.
        let (r1, r2) = (x.fa / x.hours, y.fa / y.hours);
        let half = 1.96 * (x.fa.max(1.0) / (x.hours * x.hours) + y.fa.max(1.0) / (y.hours * y.hours)).sqrt();
        assert!(
            r2 <= r1 + half,
            "σ,λ={:?}: false alarms per hour rise from {r1:.1} (h={}) to {r2:.1} (h={}) beyond ±{half:.1}",
            (a.0, a.1),
            a.2,
            b.2
        );
        pairs += 1;
        fa_seen += (x.fa > 0.0) as usize;
        // The delay property holds where detections are the fault's: where
        // false alarms compete (they latch first), "detected" runs are partly
        // noise alarms after the onset and the conditional mean delay need
        // not grow with h (h_tradeoff shows it; docs/FINDINGS.md).
        let quiet = x.fa / x.free <= 0.05 && y.fa / y.free <= 0.05;
        if quiet && x.delays.len() >= 5 && y.delays.len() >= 5 {
            let stats = |d: &[f64]| {
                let n = d.len() as f64;
                let m = d.iter().sum::<f64>() / n;
                (m, d.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0) / n)
            };
            let ((m1, v1), (m2, v2)) = (stats(&x.delays), stats(&y.delays));
            assert!(
                m2 >= m1 - 1.96 * (v1 + v2).sqrt(),
                "σ,λ={:?}: mean delay falls from {m1:.3} s (h={}) to {m2:.3} s (h={})",
                (a.0, a.1),
                a.2,
                b.2
            );
            delay_pairs += 1;
        }
    }
    let (mut power_pairs, mut responsive) = (0, 0);
    let pk: Vec<(i64, i64, i64, i64)> = power.keys().copied().collect();
    for w in pk.windows(2) {
        let (a, b) = (w[0], w[1]);
        if (a.0, a.1, a.2) != (b.0, b.1, b.2) {
            continue;
        }
        // Same condition: where false alarms latch first, "detections" are not the fault's.
        let free = &by_h[&(a.0, a.1, a.2)];
        if free.fa / free.free > 0.05 {
            continue;
        }
        let ((d1, n1), (d2, n2)) = (power[&a], power[&b]);
        let (p1, p2) = (d1 / n1, d2 / n2);
        let var = |p: f64, n: f64| p.mul_add(-p, p).max(1.0 / n) / n;
        assert!(
            p2 >= p1 - 1.96 * (var(p1, n1) + var(p2, n2)).sqrt(),
            "{a:?}: detection probability falls from {p1:.2} to {p2:.2} as the magnitude grows"
        );
        power_pairs += 1;
        responsive += (p2 - p1 > 0.3) as usize;
    }
    eprintln!(
        "checked {pairs} h-pairs of false-alarm rates ({fa_seen} with alarms), {delay_pairs} of mean delays, {power_pairs} magnitude pairs ({responsive} with a rise > 0.3)"
    );
    // Not vacuous: the study has false alarms, delays and a power curve that rises.
    assert!(fa_seen >= 4 && delay_pairs >= 4 && responsive >= 2);
    // The power table: at σ = 1e-6, h = 1, λ = 6 a 1e-2 rad bias is seen on
    // its onset step (its velocity spike, 1 rad/s, is far above λσ̂_r).
    let table = scara_mc::results::power::power_table(&out).unwrap().unwrap();
    let (ts, th, tl, tm, tp) = (
        column(&table, "noise.sigma"),
        column(&table, "h"),
        column(&table, "lambda"),
        column(&table, "magnitude"),
        column(&table, "detection_prob"),
    );
    let delay_mean = column(&table, "delay_mean");
    let row = (0..table.height())
        .find(|&r| ts[r] == Some(1e-6) && th[r] == Some(1.0) && tl[r] == Some(6.0) && tm[r] == Some(1e-2))
        .expect("a power-table row for σ = 1e-6, h = 1, λ = 6, 1e-2");
    assert!(tp[row].unwrap() >= 0.9 && delay_mean[row].unwrap() <= 0.011, "{:?} {:?}", tp[row], delay_mean[row]);
    // The same output draws the operating characteristic and power curves,
    // one set per noise level.
    let names: Vec<String> = scara_mc::results::plots::figures(&out).unwrap().into_iter().map(|f| f.name).collect();
    // Named by what they show, not by an index.
    for want in [
        "operating_characteristic__noise.sigma=1e-6",
        "operating_characteristic__noise.sigma=1e-5",
        "power__noise.sigma=1e-6",
        "power__noise.sigma=1e-5",
    ] {
        assert!(names.iter().any(|n| n == want), "{names:?}");
    }
}
