//! A study's own arm (`[plant] link_lengths, com_distances, masses,
//! inertias, gravity`): held against MODEL.md §1's closed forms, the
//! reference's forward kinematics and the controller's start-up hold,
//! written here from the equations rather than from the code.

use scara_mc::engine::reference::{self as sim, StepRecord};
use scara_mc::model::plant::{PlantParams, Vec3};
use scara_mc::study::Study;

use crate::support::{parse_study, refused_study};

/// An arm unlike the paper's: shorter, heavier links, another g.
const ARM: &str = r#"
[study]
seed = 5
replicates = 2
episode = 3.0
[plant]
link_lengths = [0.9, 0.75]
com_distances = [0.4, 0.35]
masses = [0.7, 0.4, 0.15]
inertias = [0.03, 0.025, 0.04]
gravity = 9.78
payload = 0.02
[fault]
type = "none"
"#;

fn parse(text: &str) -> Result<Study, String> {
    parse_study(text, "arm")
}

fn refused(text: &str) -> String {
    refused_study(text, "arm")
}

/// M(q) of MODEL.md §1 for an RRP SCARA, written out term by term: link 1
/// about its axis, link 2 and the quill (I3 turns with link 2) at a1 + lc2
/// and a1 + a2; m3 includes the payload.
fn mass_matrix_closed_form(p: &PlantParams, q2: f64) -> [f64; 4] {
    let m3 = p.m3 + p.payload;
    let c2 = q2.cos();
    let m11 = p.i1
        + p.i2
        + p.i3
        + p.m1 * p.lc1 * p.lc1
        + p.m2 * (p.a1 * p.a1 + p.lc2 * p.lc2 + 2.0 * p.a1 * p.lc2 * c2)
        + m3 * (p.a1 * p.a1 + p.a2 * p.a2 + 2.0 * p.a1 * p.a2 * c2);
    let m12 = p.i2 + p.i3 + p.m2 * (p.lc2 * p.lc2 + p.a1 * p.lc2 * c2) + m3 * (p.a2 * p.a2 + p.a1 * p.a2 * c2);
    let m22 = p.i2 + p.i3 + p.m2 * p.lc2 * p.lc2 + m3 * p.a2 * p.a2;
    [m11, m12, m22, m3]
}

#[test]
fn the_study_arm_reaches_the_plant_and_the_controller() {
    let study = parse(ARM).unwrap();
    let inst = study.instance(0);
    let p = inst.plant;
    assert_eq!((p.a1, p.a2, p.lc1, p.lc2), (0.9, 0.75, 0.4, 0.35));
    assert_eq!((p.m1, p.m2, p.m3, p.i1, p.i2, p.i3), (0.7, 0.4, 0.15, 0.03, 0.025, 0.04));
    assert_eq!((p.gravity, p.payload), (9.78, 0.02));
    // The controller knows the arm but not the payload.
    assert_eq!((inst.gains.m3_nominal, inst.gains.g_nominal), (0.15, 9.78));
    for q2 in [-2.0, -0.3, 0.0, 0.7, 2.5] {
        let m = p.mass_matrix(&Vec3::new(0.1, q2, 0.2));
        let want = mass_matrix_closed_form(&p, q2);
        for (got, want) in [m.m11, m.m12, m.m22, m.m33].iter().zip(want) {
            assert!((got - want).abs() <= 1e-14 * want.abs(), "q2 = {q2}: {got} against {want}");
        }
    }
    let g = p.gravity();
    assert_eq!((g.x, g.y), (0.0, 0.0));
    assert!((g.z - 0.17 * 9.78).abs() < 1e-14, "{g}");
}

/// The joint-space reference is the path's inverse kinematics on the
/// study's links: forward kinematics with a1 = 0.9, a2 = 0.75, written
/// here, gives back the task-space path at every step.
#[test]
fn the_reference_is_solved_on_the_study_links() {
    let study = parse(ARM).unwrap();
    let reference = &study.context.references[0];
    let (a1, a2) = (0.9, 0.75);
    for r in &reference.rows {
        let (q1, q12) = (r.q.x, r.q.x + r.q.y);
        let (x, y) = (a1 * q1.cos() + a2 * q12.cos(), a1 * q1.sin() + a2 * q12.sin());
        assert!((x - r.xyz.x).abs() < 1e-12 && (y - r.xyz.y).abs() < 1e-12, "{r:?}");
    }
    // The paper's arm (1 m links) solves the same path to other angles.
    let paper = parse("[study]\nseed = 5\nreplicates = 2\nepisode = 3.0\n[fault]\ntype = \"none\"\n").unwrap();
    let (mine, theirs) = (&reference.rows[10].q, &paper.context.references[0].rows[10].q);
    assert!((mine - theirs).norm() > 1e-3, "{mine} and {theirs}");
}

/// Before two measurements exist the controller holds gravity with the
/// nominal arm: τ3,0 = m3 g + M̄3 (q̈3,ref(0) + K1,3 sign(0)), since e = ė = 0
/// on the reference without noise and sign(0) = +1 (MODEL.md), with the
/// study's m3 and g and not the payload.
#[test]
fn the_start_up_hold_uses_the_study_m3_and_g() {
    let study = parse(ARM).unwrap();
    let inst = study.instance(0);
    let mut rows: Vec<StepRecord> = Vec::new();
    let out = sim::simulate(&inst, &study.context, Some(&mut |r: &StepRecord| rows.push(*r)));
    let first = &rows[0];
    let want = 0.15 * 9.78 + inst.gains.mbar[2] * (first.reference.qdd.z + inst.gains.k1[2]);
    assert!((first.tau.z - want).abs() < 1e-12, "τ3,0 = {} against {want}", first.tau.z);
    // The paper's gains were tuned for the paper's arm; on this heavier one
    // the loop stays bounded but tracks to about 2.4 cm, not the paper's
    // sub-centimetre (a study's gains are its own to set).
    assert!(!out.diverged);
}

#[test]
fn an_arm_that_cannot_be_is_refused_with_its_field() {
    let with = |plant: &str| format!("[study]\nseed = 5\nreplicates = 2\n[plant]\n{plant}\n[fault]\ntype = \"none\"\n");
    let msg = refused(&with("masses = [0.5, 0.0, 0.1]"));
    assert!(msg.contains("plant.masses.2") && msg.contains("must be a positive number, got 0"), "{msg}");
    let msg = refused(&with("inertias = [0.02, -0.03, 0.05]"));
    assert!(msg.contains("plant.inertias.2"), "{msg}");
    let msg = refused(&with("link_lengths = [0.0, 1.0]"));
    assert!(msg.contains("plant.link_lengths.1"), "{msg}");
    let msg = refused(&with("com_distances = [1.5, 0.5]"));
    assert!(msg.contains("plant.com_distances.1") && msg.contains("from 0 to plant.link_lengths.1 = 1 m"), "{msg}");
    let msg = refused(&with("gravity = -9.81"));
    assert!(msg.contains("plant.gravity"), "{msg}");
    // The paper's path reaches 1.47 m from the base; these links reach 0.5 m.
    let msg = refused(&with("link_lengths = [0.3, 0.2]\ncom_distances = [0.15, 0.1]"));
    assert!(
        msg.contains("leaves the workspace") && msg.contains("planar radius") && msg.contains("[0.3, 0.2]"),
        "{msg}"
    );
    // The payload's bound follows the study's m3.
    let msg = refused(&with("masses = [0.5, 0.3, 0.4]\npayload = -0.5"));
    assert!(msg.contains("−m3 = −0.4 kg"), "{msg}");
}
