//! The encoder (`[noise] resolution`, docs/MODEL.md §2): every reading a
//! whole number of counts, q_m = r · floor((q + σ n + Δq) / r + ½), taken
//! before the velocity difference and frozen as read by a stuck sensor.

use scara_mc::engine::reference::{self as sim, StepRecord};
use scara_mc::model::instance::Outcome;
use scara_mc::results::stats::paired_t;
use scara_mc::study::Study;

use crate::repo;

const R: [f64; 3] = [2e-4, 5e-4, 1e-5];

fn study(fault: &str) -> Study {
    let text = format!(
        "[study]\nseed = 3\nepisode = 2.0\n[noise]\nresolution = [{}, {}, {}]\n[fault]\n{fault}\n",
        R[0], R[1], R[2]
    );
    Study::from_text(&text, "encoder.toml", &repo().join("studies"), "encoder").unwrap_or_else(|e| panic!("{e}"))
}

fn records(study: &Study) -> Vec<StepRecord> {
    let mut out = Vec::new();
    sim::simulate(&study.instance(0), &study.context, Some(&mut |r: &StepRecord| out.push(*r)));
    out
}

#[test]
fn each_reading_is_the_nearest_count_of_the_true_position() {
    let s = study("type = \"none\"");
    let recs = records(&s);
    assert_eq!(recs.len(), 200);
    let ts = s.context.ts;
    for w in recs.windows(2) {
        let (prev, now) = (&w[0], &w[1]);
        for j in 0..3 {
            let want = R[j] * (now.truth.q[j] / R[j] + 0.5).floor();
            assert_eq!(now.qm[j], want, "step {} joint {}", now.k, j + 1);
            assert!((now.qm[j] - now.truth.q[j]).abs() <= 0.5 * R[j] * (1.0 + 1e-9));
            assert_eq!(now.qdm[j], (now.qm[j] - prev.qm[j]) / ts, "the velocity differences the counts");
        }
    }
    // A slow joint reads the same count on neighbouring steps: zero velocity.
    let still = recs.windows(2).filter(|w| w[0].qm[2] == w[1].qm[2]).count();
    assert!(still < recs.len(), "q3 moves by more than a count over the episode");
}

#[test]
fn a_bias_is_added_before_the_count_and_a_stuck_sensor_freezes_a_count() {
    let s = study("type = \"bias\"\njoints = [2]\nmagnitude = 0.0013\nonset = 1.0");
    let recs = records(&s);
    let after = recs.iter().find(|r| r.k == 150).unwrap();
    let want = R[1] * ((after.truth.q[1] + 0.0013) / R[1] + 0.5).floor();
    assert_eq!(after.qm[1], want);

    let s = study("type = \"stuck\"\njoints = [1]\nonset = 1.0");
    let recs = records(&s);
    let frozen = recs[99].qm[0];
    assert_eq!(frozen, R[0] * (recs[99].truth.q[0] / R[0] + 0.5).floor());
    assert!(recs[100..].iter().all(|r| r.qm[0] == frozen), "held at the count read at k_f − 1");
}

#[test]
fn a_negative_resolution_is_refused() {
    let text = "[study]\nseed = 3\n[noise]\nresolution = [1e-4, -1e-4, 0]\n";
    let e = Study::from_text(text, "encoder.toml", &repo().join("studies"), "encoder").unwrap_err().to_string();
    assert!(e.contains("noise.resolution") && e.contains("noise.resolution.2") && e.contains("from 1e-9 to 1"), "{e}");
}

/// Faults and both laws behind a 2^16-count encoder (about 1e-4 rad) and a
/// 10 µm quill scale, σ̂_r measured at those conditions.
pub const ENCODED: &str = r#"
[study]
seed = 31
replicates = 100
# Independent cells, so a law's four cells pool as 400 instances.
common_random_numbers = false
[noise]
sigma = 2e-5
resolution = [1e-4, 1e-4, 1e-5]
[residual]
weights = "builtin:increment"
sigma_r = "at_noise"
[detector]
h = 3
lambda = 6.0
[controller]
switching = "never"
[fault]
joints = { one_of = [1, 2, 3] }
magnitude = { log_uniform = [1e-3, 1e-2] }
onset = { uniform = [2.0, 8.0] }
[sweep]
fault.type = ["none", "bias", "drift", "stuck"]
controller.law = ["sign", "sat"]
"#;

pub fn encoded() -> Study {
    Study::from_text(ENCODED, "encoded.toml", &repo().join("studies"), "encoded").unwrap_or_else(|e| panic!("{e}"))
}

/// Reads one outcome column.
type Column = fn(&Outcome) -> Option<f64>;

/// Each outcome column's per-instance difference b − a has mean zero by a
/// paired t test at 99.9 % (eight columns and two rates: a shift of the
/// engine, not a chance flip, fails), where a and b are the same instances
/// on two engines. A difference of two independent-looking chaotic runs is
/// what the interval is for; intervals of a alone would reject a fair b
/// one time in six.
pub fn paired_columns_agree(label: &str, a: &[&Outcome], b: &[&Outcome]) {
    let columns: [(&str, Column); 10] = [
        ("false_alarm", |o| Some(o.false_alarm as u8 as f64)),
        ("detected", |o| Some(o.detected as u8 as f64)),
        ("detection_delay", |o| o.detection_delay),
        ("rms_err_pre_xyz", |o| o.rms_err_pre[3]),
        ("rms_err_post_xyz", |o| o.rms_err_post[3]),
        ("max_err_post_xyz", |o| o.max_err_post[3]),
        ("rms_meas_err_post_xyz", |o| o.rms_meas_err_post[3]),
        ("tau_rms_q1", |o| o.tau_rms[0]),
        ("tau_peak_q2", |o| o.tau_peak[1]),
        ("tau_tv_q1", |o| o.tau_tv[0]),
    ];
    for (name, f) in columns {
        let pairs: Vec<(f64, f64)> = a.iter().zip(b).filter_map(|(x, y)| Some((f(x)?, f(y)?))).collect();
        let d: Vec<f64> = pairs.iter().map(|(x, y)| y - x).collect();
        let Some(t) = paired_t(&d, 0.999) else { continue };
        let mean_a = pairs.iter().map(|p| p.0).sum::<f64>() / pairs.len() as f64;
        eprintln!("{label} {name}: mean {mean_a:.4e}, paired shift {:.2e} [{:.2e}, {:.2e}]", t.mean, t.lo, t.hi);
        assert!(t.lo <= 0.0 && 0.0 <= t.hi, "{label}: {name} shifts by {:.3e} [{:.3e}, {:.3e}]", t.mean, t.lo, t.hi);
    }
}

/// A reading is a step function of q: where the f32 engine's q lies within
/// its rounding of a count boundary the two engines read counts one apart,
/// and the TDC's second difference turns that into a torque spike. So with
/// an encoder the engines are held to the study-level aggregates of
/// MODEL.md §13, not to per-instance columns.
#[test]
fn the_f32_engine_agrees_with_f64_in_the_aggregates_with_an_encoder() {
    use scara_mc::engine::Engine;
    let study = encoded();
    let instances = study.instances();
    let wide = Engine::CpuF64.run(&instances, &study.context, &|_| {});
    let narrow = Engine::CpuF32.run(&instances, &study.context, &|_| {});
    let a = crate::parity::agreement(&wide, &narrow);
    eprintln!(
        "encoder, f32 vs f64 on {}: alarm step and joint identical for {}, every column within 1 % for {}",
        a.n, a.alarm_same, a.columns_within_1pct
    );
    // Per law (the four fault types pooled), 400 instances each; the sweep's
    // keys are sorted, so controller.law is outermost: cells 0–3 sign, 4–7 sat.
    for (name, sat) in [("sign", false), ("sat", true)] {
        let (w, n): (Vec<_>, Vec<_>) = (
            wide.iter().filter(|x| (x.cell >= 4) == sat).collect(),
            narrow.iter().filter(|x| (x.cell >= 4) == sat).collect(),
        );
        paired_columns_agree(name, &w, &n);
    }
}
