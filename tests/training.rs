use scara_mc::train;

use crate::repo;

/// `scara-mc train` on the shipped training file regenerates the shipped
/// weights byte for byte.
#[test]
fn retraining_with_the_same_seed_reproduces_the_shipped_weights() {
    let file = train::load_training_file(&repo().join("studies/training.toml")).unwrap();
    let trained = train::train(&file).unwrap();
    let text = |v: &dyn erased::Ser| v.json();
    for (name, json) in [
        ("paper_absolute", text(&trained.absolute)),
        ("paper_increment", text(&trained.increment)),
        ("classifier", text(&trained.classifier)),
    ] {
        let shipped = std::fs::read_to_string(repo().join(format!("weights/{name}.json"))).unwrap();
        assert!(shipped == json, "weights/{name}.json differs from a fresh training run");
    }
    // The paper's absolute-state net predicts far worse than the increment net.
    let (a, i) = (&trained.absolute.validation_rmse, &trained.increment.validation_rmse);
    for c in 0..3 {
        assert!(a[c] > 10.0 * i[c], "position channel {c}: absolute {} vs increment {}", a[c], i[c]);
    }
}

mod erased {
    pub trait Ser {
        fn json(&self) -> String;
    }
    impl<T: serde::Serialize> Ser for T {
        fn json(&self) -> String {
            serde_json::to_string_pretty(self).unwrap() + "\n"
        }
    }
}

/// σ̂_r measured in the closed loop for the series-parallel generator equals
/// the spread stored by training (two code paths, one quantity); the parallel
/// generator's spread grows with its window.
#[test]
fn calibrated_residual_spread_matches_the_stored_one() {
    use scara_mc::model::instance::Generator;
    let w: scara_mc::model::mlp::PredictorWeights = serde_json::from_str(scara_mc::study::BUILTIN_INCREMENT).unwrap();
    let sp = train::calibrate_sigma_r(&w, Generator::SeriesParallel, 1).unwrap();
    for c in 0..6 {
        assert!((sp[c] / w.sigma_r[c] - 1.0).abs() < 1e-12, "channel {c}: {} vs {}", sp[c], w.sigma_r[c]);
    }
    let w1 = train::calibrate_sigma_r(&w, Generator::Parallel, 1).unwrap();
    assert_eq!(w1, sp, "a window of one re-anchors every step");
    let w50 = train::calibrate_sigma_r(&w, Generator::Parallel, 50).unwrap();
    assert!((0..3).all(|c| w50[c] > 2.0 * sp[c]), "{w50:?} vs {sp:?}");
}
