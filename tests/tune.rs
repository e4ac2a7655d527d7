//! Your own arm's controller: an M̄ outside the range that keeps the
//! time-delay estimate stable is named, and `tune` finds one that tracks
//! the fault-free cell at least as well as the study's own (docs/MODEL.md §5).

use scara_mc::engine::{Backend, Engine};
use scara_mc::study::Study;
use scara_mc::tune::{TuneRequest, tune};

/// A heavier arm at 2 ms on a pick-and-place path, the paper's M̄ scaled
/// `mbar`, σ̂_r as `sigma_r` says.
fn heavy(sigma_r: &str, mbar: f64) -> String {
    format!(
        r#"
[study]
seed = 3
replicates = 40
episode = 2.0
control_period = 0.002
[noise]
sigma = 1e-6
[plant]
link_lengths = [0.6, 0.4]
com_distances = [0.3, 0.2]
masses = [2.0, 1.2, 0.5]
inertias = [0.06, 0.04, 0.02]
[trajectory]
kind = "waypoints"
waypoints = [[0.7, 0.2, 0.3], [0.4, 0.6, 0.2], [0.2, 0.5, 0.35]]
[residual]
weights = "builtin:increment"
sigma_r = "{sigma_r}"
[controller]
switching = "never"
mbar = {mbar}
[fault]
type = "none"
"#
    )
}

#[test]
fn an_mbar_outside_the_stable_range_is_named_with_the_range() {
    let dir = crate::scratch("tune_named");
    let study = Study::from_text(&heavy("noise_free", 1.0), "heavy.toml", &dir, "heavy").unwrap();
    assert_eq!(study.mbar_warnings.len(), 1, "{:?}", study.mbar_warnings);
    let why = &study.mbar_warnings[0].1;
    assert!(why.starts_with("controller.mbar = 1 leaves the range") && why.contains("needs M̄ below 0."), "{why}");
    // Measured at noise, the validation runs lose control: that is the refusal's cause.
    let e = Study::from_text(&heavy("at_noise", 1.0), "heavy.toml", &dir, "heavy").unwrap_err().to_string();
    assert!(e.contains("validation runs lose control") && e.contains("controller.mbar = 1 leaves the range"), "{e}");
    assert!(!e.contains("is the episode longer than t_arm"), "{e}");
    // The paper's M̄ on the paper's arm is inside.
    let paper = Study::from_text("[study]\nseed = 1\nepisode = 1.0\n", "p.toml", &dir, "p").unwrap();
    assert!(paper.mbar_warnings.is_empty(), "{:?}", paper.mbar_warnings);
}

#[test]
fn tune_finds_an_mbar_that_tracks_at_least_as_well_as_the_studys_own() {
    let dir = crate::scratch("tune_heavy");
    // An M̄ inside the range (so the study's own value is on the grid to beat).
    let path = dir.join("heavy.toml");
    std::fs::write(&path, heavy("at_noise", 0.01)).unwrap();
    let req = TuneRequest {
        study: path.clone(),
        out: dir.join("tune"),
        values: 6,
        replicates: None,
        backend: Backend::Cpu(Engine::CpuF32),
        threads: 2,
        force: false,
        progress: false,
    };
    let lines = tune(&req).unwrap();
    assert!(lines.iter().all(|l| l.chars().count() <= scara_mc::results::text::WIDTH), "{lines:#?}");
    let csv = scara_mc::results::table::read_csv(&dir.join("tune/tune.csv")).unwrap();
    let col = |n: &str| scara_mc::results::table::f64_column(&csv, n).unwrap();
    let (scale, err, lost) = (col("mbar_scale"), col("rms_err_pre_xyz_mean_kept"), col("n_diverged"));
    let own = scale.iter().position(|s| *s == Some(1.0)).expect("the study's own M̄ is on the grid");
    // Recomputed from runs.parquet: the mean RMS error of each value's kept runs.
    let runs = scara_mc::results::table::read_parquet(&dir.join("tune/runs.parquet")).unwrap();
    let cell = scara_mc::results::table::f64_column(&runs, "cell").unwrap();
    let e = scara_mc::results::table::f64_column(&runs, "rms_err_pre_xyz").unwrap();
    for (k, want) in err.iter().enumerate() {
        let xs: Vec<f64> = (0..runs.height()).filter(|&r| cell[r] == Some(k as f64)).filter_map(|r| e[r]).collect();
        if lost[k] == Some(0.0) {
            let mean = xs.iter().sum::<f64>() / xs.len() as f64;
            assert!((want.unwrap() - mean).abs() <= 1e-12 * mean, "value {k}");
        }
    }
    let best = lines.iter().find(|l| l.contains("write `mbar = ")).expect("a value to write");
    let value: f64 = best.split("mbar = ").nth(1).unwrap().split('`').next().unwrap().parse().unwrap();
    let k = (0..csv.height())
        .find(|&k| (scale[k].unwrap() * 0.01 - value).abs() <= 1e-9 + 1e-3 * value)
        .expect("the written value is one of the grid's");
    assert_eq!(lost[k], Some(0.0));
    let own_hi = col("rms_err_pre_xyz_mean_kept_hi")[own].unwrap();
    assert!(
        err[k].unwrap() <= own_hi,
        "tracks at least as well as the study's own M̄: {:?} against {:?}",
        err[k],
        err[own]
    );
}
