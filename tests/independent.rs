use scara_mc::study::Study;
use crate::repo;

const STUDY: &str = r#"
[study]
seed = 99
replicates = 4
episode = 3.0
control_period = 0.005
common_random_numbers = false
[plant]
link_lengths = [0.9, 0.75]
com_distances = [0.4, 0.35]
masses = [0.7, 0.4, 0.15]
inertias = [0.03, 0.025, 0.04]
gravity = 9.78
payload = { uniform = [0.0, 0.03] }
friction = [0.02, 0.02, 0.1]
[trajectory]
radius = 0.2
center = [0.9, 0.5, 0.4]
[noise]
sigma = 1e-5
[residual]
weights = "builtin:increment"
[detector]
rule = "threshold"
h = 3
lambda = 5.0
[fault]
joints = { one_of = [1, 2, 3] }
onset = { uniform = [1.0, 2.0] }
[[case]]
name = "bias"
fault.type = "bias"
fault.magnitude = 0.005
[sweep]
controller.law = ["sign", "sat"]
"#;

#[test]
fn probe() {
    let study = Study::parse(STUDY, "independent.toml", &repo().join("studies"), "independent").unwrap();
    let i = study.instance(0);
    eprintln!("{i:#?}");
    let c = &study.context;
    eprintln!("seed {} ts {} steps {} substeps {} refs {} preds {}", c.seed, c.ts, c.steps, c.substeps, c.references.len(), c.predictors.len());
    let r = &c.references[0];
    eprintln!("ref a1 {} a2 {} ts {} rows {} row0 {:?}", r.a1, r.a2, r.ts, r.rows.len(), r.rows[0]);
    let p = &c.predictors[0];
    eprintln!("target {:?} sigma_r {:?} hidden {}", p.target, p.sigma_r, p.net.hidden);
}
#[allow(dead_code)]
fn types(i: scara_mc::model::instance::Instance) {
    let () = i.gains.law;
    let () = i.gains.switching;
    let () = i.fault.kind;
    let () = i.detector.rule;
    let () = i.plant;
    let () = i.gains;
    let () = i.fault;
    let () = i.detector;
}
