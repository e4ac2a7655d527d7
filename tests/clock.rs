//! The clock (`[study] control_period`): every time rule on the study's
//! own grid, held against the rules of MODEL.md written out here, and the
//! engines' agreement at 5 ms.

use scara_mc::engine::lanes::run_batch as run_batch32;
use scara_mc::engine::reference::run_batch;
use scara_mc::study::Study;

use crate::parity::{MIXED, assert_f32_agrees};
use crate::repo;
use crate::support::parse_study;

const FIVE_MS: &str = r#"
[study]
seed = 3
replicates = 3
episode = 3.0
control_period = 0.005
t_arm = 0.25
[detector]
lambda = 1e6
[controller]
switching = "oracle"
oracle_delay = 0.3
[[case]]
name = "bias"
fault.type = "bias"
fault.magnitude = 0.01
fault.onset = 1.2
[[case]]
name = "none"
fault.type = "none"
"#;

fn parse(text: &str) -> Result<Study, String> {
    parse_study(text, "clock")
}

/// K = T / t_s; the onset, arming and oracle steps are the first k with
/// k t_s at or after their times: 1.2 s → 240, 0.25 s → 50, 1.5 s → 300.
#[test]
fn a_5_ms_clock_puts_every_time_rule_on_its_grid() {
    let study = parse(FIVE_MS).unwrap();
    assert_eq!((study.context.ts, study.context.steps), (0.005, 600));
    let reference = &study.context.references[0];
    assert_eq!((reference.ts, reference.rows.len()), (0.005, 600));
    let bias = study.instance(0);
    assert_eq!((bias.fault.onset_step, bias.detector.arm_step, bias.gains.oracle_step), (240, 50, Some(300)));
    // The reference's time base: row k is the path at k t_s (its X at t = 1 s
    // equals the 10 ms clock's row 100).
    let ten = parse(&FIVE_MS.replace("control_period = 0.005\n", "")).unwrap();
    let (a, b) = (&reference.rows[200], &ten.context.references[0].rows[100]);
    assert!((a.xyz - b.xyz).norm() < 1e-12, "{:?} against {:?}", a.xyz, b.xyz);
    // A quiet detector (λ = 10^6) watches the armed fault-free steps:
    // (K − k_arm) t_s = 550 × 0.005 = 2.75 s in the fault-free case, and up
    // to the onset, (240 − 50) t_s = 0.95 s, in the biased one.
    let outcomes = run_batch(&study.instances(), &study.context, &|_| {});
    let by_case =
        |case: &str| outcomes.iter().filter(|o| study.cells[o.cell as usize].case == case).collect::<Vec<_>>();
    for o in by_case("none") {
        assert!((o.fault_free_exposure - 2.75).abs() < 1e-9, "{o:?}");
        assert!(o.switch_step.is_none());
    }
    for o in by_case("bias") {
        assert!((o.fault_free_exposure - 0.95).abs() < 1e-9, "{o:?}");
        assert_eq!(o.switch_step, Some(300));
    }
}

/// The f32 engine against f64 at 5 ms on the mixed study, at the 10 ms
/// test's size and by its rules, with columns held to 95 % (MODEL.md §13).
#[test]
fn f32_engine_agrees_with_the_f64_reference_at_5_ms() {
    let text = MIXED.replace("[study]\n", "[study]\ncontrol_period = 0.005\n");
    let study = Study::from_text(&text, "mixed5.toml", &repo().join("studies"), "mixed5").unwrap();
    assert_eq!(study.context.ts, 0.005);
    let instances = study.instances();
    let wide = run_batch(&instances, &study.context, &|_| {});
    let narrow = run_batch32(&instances, &study.context, &|_| {});
    // Twice the steps per second give a chattering sign(s) twice the chances
    // to flip on a rounding difference: 649 of 660 within 1 % when measured
    // (the rest sign-law cells, in millimetre error columns and τ's total
    // variation), so MODEL.md §13 holds t_s < 10 ms to 95 %.
    assert_f32_agrees("at 5 ms", &wide, &narrow, 0.95);
}

#[test]
fn a_clock_out_of_range_is_refused_with_its_field() {
    let with = |extra: &str| format!("[study]\nseed = 1\nreplicates = 1\n{extra}\n[fault]\ntype = \"none\"\n");
    let refused = |text: String| parse(&text).err().unwrap_or_else(|| panic!("accepted:\n{text}"));
    let msg = refused(with("control_period = 0.2"));
    assert!(msg.contains("study.control_period") && msg.contains("from 0.0001 to 0.1 s"), "{msg}");
    let msg = refused(with("control_period = 0.0"));
    assert!(msg.contains("study.control_period"), "{msg}");
    let msg = refused(with("control_period = 0.004\nepisode = 10.002"));
    assert!(msg.contains("whole number of control periods (study.control_period = 0.004 s)"), "{msg}");
    let msg = refused(with("control_period = 0.0001\nepisode = 3600.0"));
    assert!(msg.contains("36000000 control steps") && msg.contains("at most 360000"), "{msg}");
    let text = format!("{}[[case]]\nname = \"a\"\n[[case]]\nname = \"b\"\nstudy.control_period = 0.005\n", with(""));
    let msg = refused(text);
    assert!(msg.contains("control_period") && msg.contains("study-wide"), "{msg}");
}
