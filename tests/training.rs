use scara_mc::train;

use crate::repo;

/// `scara-mc train` on the shipped training file regenerates the shipped
/// weights byte for byte.
#[test]
fn retraining_with_the_same_seed_reproduces_the_shipped_weights() {
    let file = scara_mc::study::load_training_file(&repo().join("studies/training.toml")).unwrap();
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

/// A training file for another arm and a 5 ms clock, small enough to train in
/// a test: the weights record both, and `run`'s mismatch warning follows.
const OWN_ARM: &str = r#"
[training]
seed = 7
episode = 2.0
substeps = 4
hidden = 6
epochs = 3
batch = 64
learning_rate = 0.01
t_arm = 0.5
control_period = 0.005

[plant]
link_lengths = [0.9, 0.75]
com_distances = [0.4, 0.35]
masses = [0.7, 0.4, 0.15]
inertias = [0.03, 0.025, 0.04]
gravity = 9.78

[classifier]
hidden = 4
epochs = 1
batch = 64
learning_rate = 0.01
onset = 1.0
bias = [1.0e-2]
drift = []
stuck = []
noise = []
loss_of_effectiveness = []

[[trajectory]]
sphere = { radius = 0.2, center = [0.9, 0.5, 0.4], theta0 = 0.8, phi0 = 0.0, omega_theta = 0.4, omega_phi = 1.0 }
[[trajectory]]
validation = true
sphere = { radius = 0.2, center = [0.8, 0.6, 0.4], theta0 = 0.6, phi0 = 0.3, omega_theta = 0.45, omega_phi = 1.1 }
"#;

#[test]
fn a_net_records_the_arm_and_clock_it_learned_and_run_warns_on_another() {
    use scara_mc::model::mlp;
    use scara_mc::study::Study;
    let dir = crate::scratch("train-own-arm");
    std::fs::write(dir.join("training.toml"), OWN_ARM).unwrap();
    let file = scara_mc::study::load_training_file(&dir.join("training.toml")).unwrap();
    let trained = train::train(&file).unwrap();
    let (arm, ts) = train::trained_for(&trained.increment).unwrap();
    assert_eq!((arm.a1, arm.a2, arm.m1, arm.m3, arm.i3, arm.gravity, ts), (0.9, 0.75, 0.7, 0.15, 0.04, 9.78, 0.005));
    mlp::write_json(&dir.join("own.json"), &trained.increment).unwrap();
    // The shipped nets say nothing of an arm: the paper's, at 10 ms.
    let shipped = mlp::PredictorWeights::load(&repo().join("weights/paper_increment.json")).unwrap();
    let (paper, ts) = train::trained_for(&shipped).unwrap();
    assert_eq!((paper.a1, paper.m1, ts), (1.0, 0.5, 0.01));

    let study = |plant: &str, period: f64| {
        let text = format!(
            "[study]\nseed = 1\nepisode = 2.0\ncontrol_period = {period}\n[residual]\nweights = \"own.json\"\n[plant]\n{plant}\n[trajectory]\nradius = 0.2\ncenter = [0.9, 0.5, 0.4]\n"
        );
        Study::from_text(&text, "own.toml", &dir, "own").unwrap_or_else(|e| panic!("{e}"))
    };
    let own = "link_lengths = [0.9, 0.75]\ncom_distances = [0.4, 0.35]\nmasses = [0.7, 0.4, 0.15]\ninertias = [0.03, 0.025, 0.04]\ngravity = 9.78";
    assert!(study(own, 0.005).warnings.is_empty(), "{:?}", study(own, 0.005).warnings);
    let w = study(own, 0.01).warnings;
    assert!(w.len() == 1 && w[0].1.contains("control period is 0.01 s, the net learned 0.005 s"), "{w:?}");
    let heavier = own.replace("0.7, 0.4, 0.15", "0.7, 0.4, 0.3");
    let w = study(&heavier, 0.005).warnings;
    assert!(w.len() == 1 && w[0].1.contains("masses [0.7, 0.4, 0.3] kg") && w[0].1.contains("not the net's"), "{w:?}");
}

#[test]
fn a_training_file_off_its_own_clock_is_refused() {
    let dir = crate::scratch("train-refused");
    for (from, to, field) in [
        ("episode = 2.0", "episode = 2.0013", "training.episode"),
        ("t_arm = 0.5", "t_arm = 2.0", "training.t_arm"),
        ("control_period = 0.005", "control_period = 0.5", "training.control_period"),
        ("masses = [0.7, 0.4, 0.15]", "masses = [0.7, 0.0, 0.15]", "plant.masses.2"),
    ] {
        std::fs::write(dir.join("t.toml"), OWN_ARM.replace(from, to)).unwrap();
        let e = scara_mc::study::load_training_file(&dir.join("t.toml")).unwrap_err().to_string();
        assert!(e.contains(field), "{to}: {e}");
    }
}
