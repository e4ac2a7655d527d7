use scara_mc::training;

use crate::repo;

/// `scara-mc train` on the shipped training file regenerates the shipped
/// weights byte for byte.
#[test]
fn retraining_with_the_same_seed_reproduces_the_shipped_weights() {
    let file = training::load_training_file(&repo().join("studies/training.toml")).unwrap();
    let trained = training::train(&file).unwrap();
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
