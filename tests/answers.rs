//! Questions and answers (docs/MODEL.md §11.7): each answer recomputed
//! here from the folder's detection.csv, summary.csv or runs with exact
//! quantiles of statrs, never from the answer's own code.

use scara_mc::results::answers::{self, Answer};
use scara_mc::results::ledger::Check;
use scara_mc::results::table::{f64_column, read_csv, strs};
use scara_mc::study::Study;
use statrs::distribution::{Beta, Binomial, ContinuousCDF, DiscreteCDF, Gamma};

/// Two noise levels (the reference 1e-6, and 1e-5, which alarms far more at
/// the reference's thresholds), a fault-free and a bias case, a small grid.
pub const TWO_NOISES: &str = r#"
[study]
seed = 77
replicates = 1000
episode = 2.0
[residual]
weights = "builtin:increment"
[controller]
switching = "never"
[fault]
joints = { one_of = [1, 2, 3] }
onset = 1.2
magnitude = 1e-3
[[case]]
name = "fault-free"
fault.type = "none"
[[case]]
name = "bias"
fault.type = "bias"
[sweep]
noise.sigma = [1e-6, 1e-5]
[evaluate]
h = [1, 3]
lambda = [3, 3.2, 3.4, 3.6, 3.8, 4, 5, 6, 8, 10, 14, 20, 30, 50, 80]

[[question]]
name = "at_low_noise"
kind = "calibrate"
target_fa_per_hour = [300]
on = { "noise.sigma" = 1e-6 }
"#;

fn run(name: &str, text: &str) -> (std::path::PathBuf, Study) {
    crate::support::run_study_text(&crate::scratch(name), &format!("{name}.toml"), text)
}

fn answer(out: &std::path::Path, study: &Study) -> Vec<Answer> {
    answers::answer_with(out, &study.questions(), Check::Verify, "test").unwrap()
}

/// The one-sided 95 % Garwood upper bound on a rate, x events in t hours.
fn rate_upper(x: f64, t: f64) -> f64 {
    Gamma::new(x + 1.0, 1.0).unwrap().inverse_cdf(0.95) / t
}

#[test]
fn a_reference_calibration_is_the_reference_groups_lambda_read_off_every_group() {
    let (out, study) = run("answers_reference", TWO_NOISES);
    let got = answer(&out, &study);
    assert_eq!(got.len(), 1);
    assert!(got[0].lines.iter().all(|l| l.chars().count() <= scara_mc::results::text::WIDTH), "{:#?}", got[0].lines);
    let det = read_csv(&out.join("detection.csv")).unwrap();
    let (sigma, case, h, lam) = (
        strs(&det, "noise.sigma").unwrap(),
        strs(&det, "case").unwrap(),
        f64_column(&det, "h").unwrap(),
        f64_column(&det, "lambda").unwrap(),
    );
    let (x, hours) =
        (f64_column(&det, "n_false_alarm").unwrap(), f64_column(&det, "fault_free_exposure_hours").unwrap());
    let detp = f64_column(&det, "detection_prob").unwrap();
    let row = |s: &str, c: &str, hh: f64, l: f64| {
        (0..det.height())
            .find(|&i| {
                sigma[i].parse::<f64>().unwrap() == s.parse::<f64>().unwrap()
                    && case[i] == c
                    && h[i] == Some(hh)
                    && lam[i] == Some(l)
            })
            .unwrap()
    };
    let lambdas = [3.0, 3.2, 3.4, 3.6, 3.8, 4.0, 5.0, 6.0, 8.0, 10.0, 14.0, 20.0, 30.0, 50.0, 80.0];
    // λ*(h) of the reference (σ = 1e-6): the smallest λ whose bound meets 300 per hour.
    let star = |s: &str, hh: f64| {
        lambdas.iter().copied().find(|&l| {
            let i = row(s, "fault-free", hh, l);
            rate_upper(x[i].unwrap(), hours[i].unwrap()) <= 300.0
        })
    };
    let ans = read_csv(&out.join("answers/at_low_noise.csv")).unwrap();
    assert_eq!(ans.height(), 2 * 2, "2 groups × 2 h × 1 faulty case");
    let a_sigma = strs(&ans, "noise.sigma").unwrap();
    let col = |n: &str| f64_column(&ans, n).unwrap();
    let (a_h, a_star, a_own, a_fa, a_lo, a_hi) = (
        col("h"),
        col("lambda_star"),
        col("own_lambda_star"),
        col("false_alarms_per_hour"),
        col("false_alarms_per_hour_lo"),
        col("false_alarms_per_hour_hi"),
    );
    let (ratio, r_lo, r_hi, a_det) =
        (col("ratio_to_reference"), col("ratio_to_reference_lo"), col("ratio_to_reference_hi"), col("detection_prob"));
    let verdict = strs(&ans, "verdict").unwrap();
    let (mut exceeded, mut finite_ratios) = (false, 0);
    for k in 0..ans.height() {
        let (s, hh) = (a_sigma[k].as_str(), a_h[k].unwrap());
        let l = star("1e-6", hh).expect("the reference meets 300 per hour on this grid");
        assert_eq!(a_star[k], Some(l), "row {k}");
        assert_eq!(a_own[k], star(s, hh), "row {k}: the group's own λ*");
        let (i, r) = (row(s, "fault-free", hh, l), row("1e-6", "fault-free", hh, l));
        let (xi, ti, xr, tr) = (x[i].unwrap(), hours[i].unwrap(), x[r].unwrap(), hours[r].unwrap());
        assert!((a_fa[k].unwrap() - xi / ti).abs() <= 1e-9 * (xi / ti).max(1.0), "row {k}");
        // Garwood ends: χ² quantiles, from statrs' Gamma.
        let lo = if xi == 0.0 { 0.0 } else { Gamma::new(xi, 1.0).unwrap().inverse_cdf(0.025) / ti };
        let hi = Gamma::new(xi + 1.0, 1.0).unwrap().inverse_cdf(0.975) / ti;
        assert!((a_lo[k].unwrap() - lo).abs() <= 1e-6 * hi && (a_hi[k].unwrap() - hi).abs() <= 1e-6 * hi, "row {k}");
        assert_eq!(a_det[k], detp[row(s, "bias", hh, l)], "row {k}: detection at the reference's λ*");
        if s.parse::<f64>().unwrap() == 1e-6 {
            assert_eq!((ratio[k], r_lo[k], r_hi[k]), (Some(1.0), Some(1.0), Some(1.0)), "the reference itself");
            continue;
        }
        // The interval's ends invert the conditional binomial: x_i of x_i + x_r at π(ρ).
        let n = (xi + xr) as u64;
        let pi = |rho: f64| rho * ti / (rho * ti + tr);
        let binom = |p: f64| Binomial::new(p, n).unwrap();
        let upper_tail = 1.0 - binom(pi(r_lo[k].unwrap())).cdf(xi as u64 - 1);
        assert!((upper_tail - 0.025).abs() < 1e-6, "row {k}: {upper_tail}");
        if xr == 0.0 {
            // No reference alarm: no point ratio, and no upper end.
            assert_eq!((ratio[k], r_hi[k]), (None, Some(f64::INFINITY)), "row {k}");
        } else {
            assert!((ratio[k].unwrap() - (xi / ti) / (xr / tr)).abs() <= 1e-9 * ratio[k].unwrap(), "row {k}");
            let lower_tail = binom(pi(r_hi[k].unwrap())).cdf(xi as u64);
            assert!((lower_tail - 0.025).abs() < 1e-6, "row {k}: {lower_tail}");
            finite_ratios += 1;
        }
        // The verdict: the one-sided bounds at 95 % against the target.
        let lower90 = if xi == 0.0 { 0.0 } else { Gamma::new(xi, 1.0).unwrap().inverse_cdf(0.05) / ti };
        let want = if rate_upper(xi, ti) <= 300.0 {
            "holds"
        } else if lower90 > 300.0 {
            "exceeds"
        } else {
            "unsettled"
        };
        assert_eq!(verdict[k], want, "row {k}");
        exceeded |= want == "exceeds";
    }
    assert!(exceeded, "ten times the noise exceeds the low-noise λ*'s target: the answer says so");
    assert!(finite_ratios > 0, "some reference alarms at its λ*: a ratio with both ends is tested");
    // `answer` gives the same file again, and refuses an edited one.
    let before = std::fs::read(out.join("answers/at_low_noise.csv")).unwrap();
    answer(&out, &study);
    assert_eq!(std::fs::read(out.join("answers/at_low_noise.csv")).unwrap(), before);
    scara_mc::results::ledger::verify(&out).expect("the answer is in the ledger");
}

/// Every stuck-sensor run loses control (the true error passes §10.2's
/// bound within a second of the onset); fault-free runs never do.
pub const STUCK: &str = r#"
[study]
seed = 5
replicates = 40
episode = 3.0
[noise]
sigma = 1e-6
[residual]
weights = "builtin:increment"
[controller]
switching = "never"
[fault]
joints = [1, 2]
onset = 1.0
[[case]]
name = "fault-free"
fault.type = "none"
[[case]]
name = "stuck"
fault.type = "stuck"

[[question]]
name = "stuck_against_fault_free"
kind = "compare"
a = { case = "fault-free" }
b = { case = "stuck" }
columns = ["rms_err_post_xyz"]
"#;

/// The 95 % Clopper–Pearson interval from statrs' Beta quantiles.
fn clopper_pearson(x: f64, n: f64) -> (f64, f64) {
    let lo = if x == 0.0 { 0.0 } else { Beta::new(x, n - x + 1.0).unwrap().inverse_cdf(0.025) };
    let hi = if x == n { 1.0 } else { Beta::new(x + 1.0, n - x).unwrap().inverse_cdf(0.975) };
    (lo, hi)
}

#[test]
fn loss_of_control_is_an_outcome_with_its_interval_and_compared() {
    let (out, study) = run("answers_stuck", STUCK);
    let summary = read_csv(&out.join("summary.csv")).unwrap();
    let col = |n: &str| f64_column(&summary, n).unwrap();
    let (n, lost, p, lo, hi) = (
        col("n_runs"),
        col("n_diverged"),
        col("loss_of_control_prob"),
        col("loss_of_control_prob_lo"),
        col("loss_of_control_prob_hi"),
    );
    let case = strs(&summary, "case").unwrap();
    for r in 0..summary.height() {
        let (x, m) = (lost[r].unwrap(), n[r].unwrap());
        assert_eq!(p[r], Some(x / m));
        let (l, h) = clopper_pearson(x, m);
        assert!((lo[r].unwrap() - l).abs() < 1e-9 && (hi[r].unwrap() - h).abs() < 1e-9, "{r}");
        match case[r].as_str() {
            "stuck" => assert_eq!(x, m, "every stuck run loses control"),
            _ => assert_eq!(x, 0.0),
        }
    }
    let after = col("loss_of_control_after_onset_median_s");
    let stuck = case.iter().position(|c| c == "stuck").unwrap();
    assert!(after[stuck].is_some_and(|s| s > 0.0 && s < 2.0), "{:?}", after[stuck]);
    let lines = scara_mc::results::aggregate::loss_of_control_lines(
        &scara_mc::results::table::read_parquet(&out.join("summary.parquet")).unwrap(),
    )
    .unwrap();
    assert!(lines[0].starts_with("lost control: stuck: 100.0 % ["), "{lines:?}");
    assert!(lines[0].contains("in its one cell") && lines[0].contains("s after onset (median)"), "{lines:?}");
    // The compare question pairs it: every pair differs, B − A = 1, no pair dropped from it.
    let got = answer(&out, &study);
    let csv = read_csv(&out.join("answers/stuck_against_fault_free.csv")).unwrap();
    let column = strs(&csv, "column").unwrap();
    let k = column.iter().position(|c| c == "loss_of_control").expect("loss of control is among the rows");
    assert_eq!(f64_column(&csv, "mean_diff").unwrap()[k], Some(1.0));
    assert_eq!(f64_column(&csv, "n_pairs").unwrap()[k], Some(40.0));
    let e = column.iter().position(|c| c == "rms_err_post_xyz").unwrap();
    assert_eq!(f64_column(&csv, "n_dropped_b").unwrap()[e], Some(40.0), "the stuck side has no post-fault error");
    assert_eq!(f64_column(&csv, "n_dropped_a").unwrap()[e], Some(0.0));
    assert!(got[0].lines.iter().any(|l| l.contains("lost control") && l.contains("40 B")), "{:#?}", got[0].lines);
    // The report leads with who lost control, then the question's answer as printed, then the summary.
    let html = std::fs::read_to_string(scara_mc::results::report::write_report(&out).unwrap()).unwrap();
    let at = |what: &str| html.find(what).unwrap_or_else(|| panic!("{what} is in the report"));
    let (lost, question, summary) =
        (at("<h2>Loss of control</h2>"), at("<h2>Question: stuck_against_fault_free</h2>"), at("<h2>Summary"));
    assert!(lost < question && question < summary);
    assert!(html.contains("lost control: stuck: 100.0 %") && html.contains("pairs left out"), "the printed answer");
}

#[test]
fn run_names_lost_control_first_and_keeps_every_line_within_the_width() {
    let dir = crate::scratch("answers_cli_stuck");
    let path = dir.join("stuck.toml");
    std::fs::write(&path, STUCK).unwrap();
    let out = dir.join("out");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_scara-mc"))
        .current_dir(crate::repo())
        .args([
            "run".as_ref(),
            path.as_os_str(),
            "--backend".as_ref(),
            "cpu".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ])
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{stderr}");
    let at = stdout.lines().position(|l| l.starts_with("lost control: stuck")).expect("named");
    assert!(at < 40, "{stdout}");
    let wide: Vec<&str> = stdout.lines().chain(stderr.lines()).filter(|l| l.chars().count() > 120).collect();
    assert!(wide.is_empty(), "{wide:#?}");
}

#[test]
fn a_case_that_always_loses_control_is_a_marked_panel_not_a_missing_one() {
    let text = STUCK
        .replace("[controller]\nswitching = \"never\"\n", "")
        .replace(
            "[[question]]",
            "[sweep]\ncontroller.switching = [\"never\", \"oracle\"]\ncontroller.k2 = [3.0, 6.1]\n\n[[question]]",
        )
        .replace("replicates = 40", "replicates = 8");
    let (out, _) = run("answers_stuck_figure", &text);
    let figures = scara_mc::results::plots::figures(&out).unwrap();
    let regret = figures.iter().find(|f| f.name == "regret_vs_k2").expect("the regret figure is drawn");
    let stuck: Vec<_> = regret.panels.iter().filter(|p| p.title.starts_with("stuck")).collect();
    assert!(!stuck.is_empty(), "{:?}", regret.panels.iter().map(|p| &p.title).collect::<Vec<_>>());
    assert!(stuck.iter().all(|p| p.remarks.iter().any(|r| r.contains("every run of this case lost control"))));
}

#[test]
fn a_mean_delay_of_fewer_than_five_detections_is_dashed_and_says_so() {
    let (out, _) = run(
        "answers_thin_delays",
        &TWO_NOISES.replace("replicates = 1000", "replicates = 200").replace("magnitude = 1e-3", "magnitude = 1e-4"),
    );
    let figures = scara_mc::results::plots::figures(&out).unwrap();
    // Recomputed from detection.csv: λ*(h) per target of the figure, then the
    // bias cell's detections there; a line is thin where some target has 1-4.
    let det = read_csv(&out.join("detection.csv")).unwrap();
    let (sigma, case, h, lam) = (
        f64_column(&det, "noise.sigma").unwrap(),
        strs(&det, "case").unwrap(),
        f64_column(&det, "h").unwrap(),
        f64_column(&det, "lambda").unwrap(),
    );
    let (x, hours, n_det) = (
        f64_column(&det, "n_false_alarm").unwrap(),
        f64_column(&det, "fault_free_exposure_hours").unwrap(),
        f64_column(&det, "n_detected").unwrap(),
    );
    let lambdas = [3.0, 3.2, 3.4, 3.6, 3.8, 4.0, 5.0, 6.0, 8.0, 10.0, 14.0, 20.0, 30.0, 50.0, 80.0];
    let row = |s: f64, c: &str, hh: f64, l: f64| {
        (0..det.height())
            .find(|&i| sigma[i] == Some(s) && case[i] == c && h[i] == Some(hh) && lam[i] == Some(l))
            .unwrap()
    };
    let mut thin_seen = 0;
    for s in [1e-6, 1e-5] {
        let fig = figures
            .iter()
            .find(|f| f.name == format!("matched_false_alarms__noise.sigma={}", scara_mc::study::number_label(s)))
            .expect("one matched figure per noise level, named by it");
        let delay = fig.panels.iter().find(|p| p.title.contains("mean delay")).unwrap();
        for hh in [1.0, 3.0] {
            let thin = scara_mc::results::plots::TARGETS_PER_HOUR.iter().any(|&t| {
                let star = lambdas.iter().copied().find(|&l| {
                    let i = row(s, "fault-free", hh, l);
                    rate_upper(x[i].unwrap(), hours[i].unwrap()) <= t
                });
                star.is_some_and(|l| n_det[row(s, "bias", hh, l)].is_some_and(|n| (1.0..5.0).contains(&n)))
            });
            let label = |l: &scara_mc::results::plots::Line| l.label.clone().unwrap_or_default();
            let dashed =
                delay.lines.iter().any(|l| label(l) == format!("h = {hh} (dashed: < 5 detections at a target)"));
            assert_eq!(thin, dashed, "σ = {s}, h = {hh}");
            thin_seen += thin as usize;
        }
    }
    assert!(thin_seen > 0, "the study has a thin line to test");
}

/// A compare question's decisions: each 0/1 column's row is one, its
/// sequence drawn at 1 − 0.05/D so that the D hold together at 95 %,
/// settled by its sign or, with a `resolution`, by its width; a column of
/// no known range is no decision.
#[test]
fn a_compare_questions_decisions_share_the_error_budget() {
    use scara_mc::results::stats::normal_mixture_cs;
    let text = STUCK.replace(
        "columns = [\"rms_err_post_xyz\"]",
        "columns = [\"rms_err_post_xyz\", \"false_alarm\"]\nresolution = { false_alarm = 0.9 }",
    );
    let (out, study) = run("answers_decisions", &text);
    let got = answer(&out, &study);
    let csv = read_csv(&out.join("answers/stuck_against_fault_free.csv")).unwrap();
    let column = strs(&csv, "column").unwrap();
    let col = |n: &str| f64_column(&csv, n).unwrap();
    let (n, mean, lo, hi, level) =
        (col("n_pairs"), col("mean_diff"), col("settle_cs_lo"), col("settle_cs_hi"), col("settle_confidence"));
    let settled: Vec<Option<bool>> = csv.column("settled").unwrap().bool().unwrap().iter().collect();
    let want_level = 1.0 - 0.05 / 2.0; // loss_of_control and false_alarm
    for r in 0..csv.height() {
        if column[r] == "rms_err_post_xyz" {
            assert_eq!((lo[r], settled[r], level[r]), (None, None, None), "no known range: no decision");
            continue;
        }
        assert_eq!(level[r], Some(want_level), "{}", column[r]);
        let m = n[r].unwrap();
        let (l, h) = normal_mixture_cs((m * mean[r].unwrap()).round(), m as u64, 2.0, want_level, 1000);
        assert!((lo[r].unwrap() - l).abs() < 1e-12 && (hi[r].unwrap() - h).abs() < 1e-12, "{}", column[r]);
        let by_width = column[r] == "false_alarm" && (h - l) / 2.0 <= 0.9;
        assert_eq!(settled[r], Some(l > 0.0 || h < 0.0 || by_width), "{}", column[r]);
    }
    let lost = column.iter().position(|c| c == "loss_of_control").unwrap();
    assert_eq!(settled[lost], Some(true), "every stuck run loses control: B − A = 1 on 40 pairs");
    assert_eq!(col("pairs_to_settle")[lost], Some(0.0));
    let line = got[0].lines.iter().find(|l| l.starts_with("anytime-valid:")).expect("the decisions are printed");
    assert!(line.contains("of 2 differences") && line.contains("97.50 %"), "{line}");
    // A resolution for a column the comparison does not read is refused, naming it.
    let bad = STUCK.replace(
        "columns = [\"rms_err_post_xyz\"]",
        "columns = [\"rms_err_post_xyz\"]\nresolution = { detected = 0.1 }",
    );
    let (out, study) = run("answers_bad_resolution", &bad);
    let e = answers::answer_with(&out, &study.questions(), Check::Verify, "test").err().expect("refused");
    assert!(format!("{e:#}").contains("`detected`, which the comparison does not read"), "{e:#}");
}

/// A calibrate question of T targets shares the sequences' α among them:
/// each target's D decisions at 1 − 0.05/(T · D), so that all of the
/// question's decisions hold together at 95 % (λ* stays at the fixed-n
/// 95 % bound).
#[test]
fn a_calibrate_questions_targets_share_the_error_budget() {
    let text = TWO_NOISES
        .replace("target_fa_per_hour = [300]\non = { \"noise.sigma\" = 1e-6 }", "target_fa_per_hour = [300, 1000]");
    let (out, study) = run("answers_two_targets", &text);
    answer(&out, &study);
    let csv = read_csv(&out.join("answers/at_low_noise.csv")).unwrap();
    let (value, level, star) = (
        f64_column(&csv, "target_value").unwrap(),
        f64_column(&csv, "settled_confidence").unwrap(),
        f64_column(&csv, "lambda_star").unwrap(),
    );
    let (noise, h) = (strs(&csv, "noise.sigma").unwrap(), f64_column(&csv, "h").unwrap());
    for target in [300.0, 1000.0] {
        let rows: Vec<usize> = (0..csv.height()).filter(|&r| value[r] == Some(target) && star[r].is_some()).collect();
        let mut decisions: Vec<(String, Option<f64>)> = rows.iter().map(|&r| (noise[r].clone(), h[r])).collect();
        decisions.sort_by(|a, b| a.partial_cmp(b).unwrap());
        decisions.dedup();
        let want = 1.0 - 0.05 / (2.0 * decisions.len() as f64);
        assert!(!rows.is_empty(), "target {target} has a λ*");
        for r in rows {
            assert!((level[r].unwrap() - want).abs() < 1e-15, "target {target}: {:?} vs {want}", level[r]);
        }
    }
    // calibration.csv, one target at a time, keeps each target's whole α.
    let own = scara_mc::results::calibrate::calibrate_table(
        &scara_mc::results::table::read_parquet(&out.join("detection.parquet")).unwrap(),
        scara_mc::results::calibrate::Target::PerHour(300.0),
        0.95,
    )
    .unwrap()
    .0;
    let d =
        scara_mc::results::calibrate::one_per_decision(own.iter()).iter().filter(|r| r.lambda_star.is_some()).count();
    assert!(own.iter().filter_map(|r| r.settled_confidence).all(|c| (c - (1.0 - 0.05 / d as f64)).abs() < 1e-15));
}

/// `half_width = { detection_prob = W }` makes detection at each λ* a
/// decision: its beta-binomial sequence, at 1 − 0.05 · ½ / E for the
/// target's E such rows (the λ* decisions get the other half of α), is
/// settled within ±W.
#[test]
fn detection_at_lambda_star_is_decided_within_its_half_width() {
    use scara_mc::results::stats::beta_binomial_cs;
    use scara_mc::results::table::read_parquet;
    let question = "target_fa_per_hour = [300]\non = { \"noise.sigma\" = 1e-6 }";
    let text = TWO_NOISES.replace(question, "target_fa_per_hour = [300]\nhalf_width = { detection_prob = 0.04 }");
    let (out, study) = run("answers_half_width", &text);
    let got = answer(&out, &study);
    let csv = read_csv(&out.join("answers/at_low_noise.csv")).unwrap();
    let det = read_parquet(&out.join("detection.parquet")).unwrap();
    let dcol = |n: &str| f64_column(&det, n).unwrap();
    let (dh, dl, dx, dn, dnoise) =
        (dcol("h"), dcol("lambda"), dcol("n_detected"), dcol("n_faulty"), strs(&det, "noise.sigma").unwrap());
    let dcase = strs(&det, "case").unwrap();
    let (h, star, half, level) = (
        f64_column(&csv, "h").unwrap(),
        f64_column(&csv, "lambda_star").unwrap(),
        f64_column(&csv, "detection_settle_half_width").unwrap(),
        f64_column(&csv, "settled_confidence").unwrap(),
    );
    let (noise, case) = (strs(&csv, "noise.sigma").unwrap(), strs(&csv, "fault_case").unwrap());
    let settled: Vec<Option<bool>> = csv.column("detection_settled").unwrap().bool().unwrap().iter().collect();
    let decided: Vec<usize> = (0..csv.height()).filter(|&r| half[r].is_some()).collect();
    let e = decided.len();
    assert!(e > 0, "detection is decided at some λ*");
    // The λ* decisions have the other half of α: one per group and h.
    let mut lambda_decisions: Vec<(&String, Option<f64>)> =
        (0..csv.height()).filter(|&r| star[r].is_some()).map(|r| (&noise[r], h[r])).collect();
    lambda_decisions.sort_by(|a, b| a.partial_cmp(b).unwrap());
    lambda_decisions.dedup();
    let want = 1.0 - 0.05 * 0.5 / lambda_decisions.len() as f64;
    for r in (0..csv.height()).filter(|&r| star[r].is_some()) {
        assert!((level[r].unwrap() - want).abs() < 1e-15, "row {r}: {:?} vs {want}", level[r]);
    }
    let mut done = 0;
    for r in decided {
        let i = (0..det.height())
            .find(|&i| dh[i] == h[r] && dl[i] == star[r] && dnoise[i] == noise[r] && dcase[i] == case[r])
            .expect("the detection row at λ*");
        let (lo, hi) = beta_binomial_cs(dx[i].unwrap() as u64, dn[i].unwrap() as u64, 1.0 - 0.05 * 0.5 / e as f64);
        assert!((half[r].unwrap() - (hi - lo) / 2.0).abs() < 1e-12, "row {r}");
        assert_eq!(settled[r], Some((hi - lo) / 2.0 <= 0.04), "row {r}");
        done += ((hi - lo) / 2.0 <= 0.04) as usize;
    }
    let line = got[0].lines.iter().find(|l| l.contains("detection at λ* within ±0.04")).expect("printed");
    assert!(line.contains(&format!("{done} of {e}")), "{line}");
    // Only detection_prob, in (0, 0.5], and not on a reference group.
    for (bad, want) in [
        ("half_width = { false_alarm_prob = 0.1 }", "settles detection_prob at λ*"),
        ("half_width = { detection_prob = 0.7 }", "a half-width in (0, 0.5]"),
        ("half_width = { detection_prob = 0.1 }\non = { \"noise.sigma\" = 1e-6 }", "takes no `half_width`"),
    ] {
        let text = TWO_NOISES.replace(question, &format!("target_fa_per_hour = [300]\n{bad}"));
        let e = crate::support::refused_study(&text, "bad");
        assert!(e.contains(want), "{want}: {e}");
    }
}

/// A compare question may state a range for a column of no known range
/// (`range = { COLUMN = W }`: every paired difference B − A lies in an
/// interval of width W): the column then gets the normal-mixture sequence
/// at that width and is a decision like a 0/1 column's, sharing the
/// Bonferroni level; a range the differences seen do not fit is refused.
#[test]
fn a_stated_range_makes_a_continuous_column_a_decision() {
    use scara_mc::results::stats::normal_mixture_cs;
    let bias = STUCK.replace("fault.type = \"stuck\"", "fault.type = \"bias\"\nfault.magnitude = 1e-3");
    let text = bias.replace(
        "columns = [\"rms_err_post_xyz\"]",
        "columns = [\"rms_err_post_xyz\"]\nrange = { rms_err_post_xyz = 0.5 }\nresolution = { rms_err_post_xyz = 0.2 }",
    );
    let (out, study) = run("answers_stated_range", &text);
    answer(&out, &study);
    let csv = read_csv(&out.join("answers/stuck_against_fault_free.csv")).unwrap();
    let column = strs(&csv, "column").unwrap();
    let col = |n: &str| f64_column(&csv, n).unwrap();
    let e = column.iter().position(|c| c == "rms_err_post_xyz").unwrap();
    let (n, mean) = (col("n_pairs")[e].unwrap(), col("mean_diff")[e].unwrap());
    assert!(n == 40.0 && mean != 0.0, "40 pairs that differ: {n}, {mean}");
    let level = 1.0 - 0.05 / 2.0; // loss_of_control and rms_err_post_xyz
    assert_eq!(col("settle_confidence")[e], Some(level));
    // The sum of the differences as it is (not rounded to a whole number).
    let (l, h) = normal_mixture_cs(n * mean, n as u64, 0.5, level, 1000);
    let (lo, hi) = (col("settle_cs_lo")[e].unwrap(), col("settle_cs_hi")[e].unwrap());
    assert!((lo - l).abs() < 1e-12 && (hi - h).abs() < 1e-12, "[{lo}, {hi}] against [{l}, {h}]");
    let settled: Vec<Option<bool>> = csv.column("settled").unwrap().bool().unwrap().iter().collect();
    assert_eq!(settled[e], Some(l > 0.0 || h < 0.0 || (h - l) / 2.0 <= 0.2));
    // Refused: a range the differences do not fit, one for a 0/1 column,
    // one for a column not compared.
    for (range, why) in [
        ("{ rms_err_post_xyz = 1e-12 }", "the stated range does not hold"),
        ("{ detected = 1.0 }", "`detected`, which the comparison does not read"),
        ("{ loss_of_control = 2.0 }", "a 0/1 column, whose range is known"),
    ] {
        let bad = bias
            .replace("columns = [\"rms_err_post_xyz\"]", &format!("columns = [\"rms_err_post_xyz\"]\nrange = {range}"));
        let (out, study) = run("answers_bad_range", &bad);
        let e = answers::answer_with(&out, &study.questions(), Check::Verify, "test").err().expect("refused");
        assert!(format!("{e:#}").contains(why), "{range}: {e:#}");
    }
}
