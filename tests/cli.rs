use std::process::Command;

use scara_mc::model::plant::{PlantParams, Vec3};

use crate::{repo, scratch};

fn scara() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_scara-mc"));
    c.current_dir(repo());
    c
}

#[test]
fn dynamics_command_writes_inverse_dynamics_and_the_mass_matrix() {
    let dir = scratch("cli_dynamics");
    let input = dir.join("in.csv");
    std::fs::write(
        &input,
        "q1,q2,q3,qd1,qd2,qd3,qdd1,qdd2,qdd3\n0.1,0.7,0.3,1.0,-0.5,0.2,2.0,-1.0,0.5\n-2,2.5,0,0,0,0,0,0,0\n",
    )
    .unwrap();
    let output = dir.join("out.csv");
    let st = scara().args(["dynamics", "--input"]).arg(&input).arg("--output").arg(&output).status().unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(&output).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "q1,q2,q3,qd1,qd2,qd3,qdd1,qdd2,qdd3,tau1,tau2,tau3,M11,M12,M13,M22,M23,M33");
    let p = PlantParams::default();
    for line in lines {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        assert_eq!(v.len(), 18);
        let q = Vec3::new(v[0], v[1], v[2]);
        let tau = p.inverse_dynamics(&q, &Vec3::new(v[3], v[4], v[5]), &Vec3::new(v[6], v[7], v[8]), 0.0);
        assert_eq!(&v[9..12], tau.as_slice(), "full precision round trip");
        // M22 and M33 are constant: I2 + I3 + m2 lc2² + m3 a2² and m3.
        assert!((v[15] - (0.03 + 0.05 + 0.3 * 0.25 + 0.1)).abs() < 1e-15);
        assert_eq!((v[14], v[16], v[17]), (0.0, 0.0, 0.1));
    }
    // With --study, the study's arm: M22 = I2 + I3 + m2 lc2² + m3 a2² and
    // τ3 = m3 (q̈3 + g) from its numbers, the payload not counted.
    let study = dir.join("arm.toml");
    std::fs::write(
        &study,
        "[study]\nseed = 1\nreplicates = 1\n[plant]\nlink_lengths = [0.9, 0.75]\ncom_distances = [0.4, 0.35]\nmasses = [0.7, 0.4, 0.15]\ninertias = [0.03, 0.025, 0.04]\ngravity = 9.78\npayload = 0.02\n[fault]\ntype = \"none\"\n",
    )
    .unwrap();
    let mut with_study = scara();
    with_study.args(["dynamics", "--input"]).arg(&input).arg("--output").arg(&output).arg("--study").arg(&study);
    assert!(with_study.status().unwrap().success());
    for line in std::fs::read_to_string(&output).unwrap().lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        assert!((v[15] - (0.025 + 0.04 + 0.4 * 0.35 * 0.35 + 0.15 * 0.75 * 0.75)).abs() < 1e-15, "{line}");
        assert!((v[11] - 0.15 * (v[8] + 9.78)).abs() < 1e-14, "{line}");
        assert_eq!(v[17], 0.15);
    }
    // A bad file is refused with its line and column.
    std::fs::write(&input, "q1,q2,q3,qd1,qd2,qd3,qdd1,qdd2,qdd3\n0,0,0,0,0,x,0,0,0\n").unwrap();
    let out = scara().args(["dynamics", "--input"]).arg(&input).arg("--output").arg(&output).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 2") && err.contains("`qd3`"), "{err}");
}

#[test]
fn trajectory_command_writes_one_row_per_control_step() {
    let dir = scratch("cli_trajectory");
    let output = dir.join("traj.csv");
    let st = scara().args(["trajectory", "studies/paper.toml", "--output"]).arg(&output).status().unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(&output).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "t,q1,q2,q3,qd1,qd2,qd3,qdd1,qdd2,qdd3,X,Y,Z");
    assert_eq!(lines.len(), 1001);
    let first: Vec<f64> = lines[1].split(',').map(|x| x.parse().unwrap()).collect();
    // t = 0: θ = π/4, ϑ = 0, so X = 0.3 sin(π/4) + 1, Y = 0.6, Z = 0.3 cos(π/4) + 0.5.
    let s = std::f64::consts::FRAC_1_SQRT_2;
    assert!((first[10] - (0.3 * s + 1.0)).abs() < 1e-12);
    assert!((first[11] - 0.6).abs() < 1e-12);
    assert!((first[12] - (0.3 * s + 0.5)).abs() < 1e-12);
    assert_eq!(first[3], first[12], "q3 = Z");
}

#[test]
fn run_command_prints_the_summary_and_refuses_a_bad_study() {
    let dir = scratch("cli_run");
    let out = scara().args(["run", "studies/paper.toml", "--out"]).arg(dir.join("paper")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    for case in ["Case 1", "Case 2", "Case 3"] {
        assert!(stdout.contains(case), "{stdout}");
    }
    // The study's question is answered first, and --quiet prints only that.
    let first = stdout.lines().next().unwrap_or("");
    assert!(first.starts_with("case3_against_case2 (compare)"), "{stdout}");
    let quiet = scara()
        .args(["run", "studies/paper.toml", "--quiet", "--force", "--out"])
        .arg(dir.join("paper"))
        .output()
        .unwrap();
    assert!(quiet.status.success(), "{}", String::from_utf8_lossy(&quiet.stderr));
    let (quiet_out, quiet_err) = (String::from_utf8_lossy(&quiet.stdout), String::from_utf8_lossy(&quiet.stderr));
    assert!(quiet_out.starts_with("case3_against_case2 (compare)") && !quiet_out.contains("Case 1"), "{quiet_out}");
    assert!(quiet_err.trim().is_empty(), "{quiet_err}");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[study]\nseed = 1\n[detector]\nh = 0\n").unwrap();
    let out = scara().args(["run", "--out"]).arg(dir.join("bad")).arg(&bad).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("field `detector.h`: must be at least 1"), "{err}");
    assert!(!dir.join("bad").exists(), "nothing runs on a bad file");
}

/// Runs `scara-mc ARGS` from the repository; (success, stdout, stderr).
fn scara_out(args: &[&std::ffi::OsStr]) -> (bool, String, String) {
    let out = scara().args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `scara-mc run STUDY --quiet --backend cpu --out OUT EXTRA…`.
fn run_quietly(study: &std::path::Path, out: &std::path::Path, extra: &[&str]) -> (bool, String, String) {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "run".as_ref(),
        study.as_os_str(),
        "--quiet".as_ref(),
        "--backend".as_ref(),
        "cpu".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ];
    args.extend(extra.iter().map(|s| std::ffi::OsStr::new(*s)));
    scara_out(&args)
}

/// A refused study file's message, for a study of `text`.
fn refusal(dir: &std::path::Path, name: &str, text: &str) -> String {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    let (ok, _, err) = scara_out(&["run".as_ref(), path.as_os_str(), "--out".as_ref(), dir.join(name).as_os_str()]);
    assert!(!ok, "{name}: refused");
    assert!(!dir.join(name).exists(), "{name}: nothing runs on a bad file");
    err
}

#[test]
fn messages_speak_the_study_files_words() {
    let dir = scratch("cli_messages");
    let err = refusal(&dir, "text", "[study]\nseed = 1\nreplicates = \"2\"\n");
    assert!(
        err.contains("field `study.replicates`: must be a whole number from 0 to 4294967295, got the text \"2\""),
        "{err}"
    );
    let err = refusal(&dir, "kind", "[study]\nseed = 1\nepisode = true\n");
    assert!(err.contains("field `study.episode`: must be a number, got true"), "{err}");
    let err = refusal(&dir, "switching", "[study]\nseed = 1\n[evaluate]\nh = [1]\nlambda = [3.0]\n");
    assert!(err.contains("(controller.switching = \"detector\")"), "{err}");
    let err = refusal(
        &dir,
        "cases",
        "[study]\nseed = 1\n[[case]]\nname = \"a\"\n[[case]]\nname = \"b\"\n[[case]]\nname = \"a\"\n",
    );
    assert!(err.contains("field `case[2].name`: \"a\" is already the name of case[0]"), "{err}");
    let (ok, _, err) =
        scara_out(&["run".as_ref(), "nope.toml".as_ref(), "--out".as_ref(), dir.join("nope").as_os_str()]);
    assert!(!ok && err.contains("nope.toml: no such file") && !err.contains("field"), "{err}");
    // A negative target reaches the tool, which says why it is refused.
    let (ok, _, err) =
        scara_out(&["calibrate".as_ref(), dir.as_os_str(), "--target-fa-per-hour".as_ref(), "-5".as_ref()]);
    assert!(!ok && err.contains("a target must be a positive rate") && err.contains("-5"), "{err}");
    let (ok, _, err) = scara_out(&["plot".as_ref(), dir.join("missing").as_os_str()]);
    assert!(!ok && err.contains("no such folder"), "{err}");
}

/// The null model's one-pass evaluation (residuals i.i.d. N(0, 1); the
/// exact λ* is checked in tests/null_model.rs) at 2,000 replicates and
/// seven h: a run answers with λ*(h).
fn evaluated() -> String {
    crate::null_model::NULL_EVALUATED
        .replace("replicates = 10000", "replicates = 2000")
        .replace("h = [1, 2, 3, 4]", "h = [1, 2, 3, 4, 5, 6, 7]")
}

#[test]
fn a_run_with_evaluate_writes_and_prints_its_calibration() {
    let dir = scratch("cli_headline");
    let study = dir.join("evaluated.toml");
    std::fs::write(&study, evaluated()).unwrap();
    let out = dir.join("out");
    let (ok, stdout, stderr) = run_quietly(&study, &out, &[]);
    assert!(ok, "{stderr}");
    // --quiet: the answer (λ*(h) per group, the study's default question) and nothing else.
    assert!(
        stdout.starts_with("lambda_star (calibrate): λ*(h) per group for 1, 10 and 100 false alarms per hour"),
        "{stdout}"
    );
    for target in ["1 false alarms per hour", "10 false alarms per hour", "100 false alarms per hour"] {
        assert!(stdout.contains(&format!("  for {target}: λ* is the smallest")), "{stdout}");
    }
    assert!(!stdout.contains("Summary") && stderr.trim().is_empty(), "{stdout}{stderr}");
    assert!(stdout.lines().all(|l| l.chars().count() <= scara_mc::results::text::WIDTH), "{stdout}");
    // Seven h evaluated: the answer shows h = 1, 2, 3, 5 and says where the rest are.
    assert!(stdout.contains("(h = 1, 2, 3, 5 shown of 7 evaluated"), "{stdout}");
    let h_of = |l: &str| l.split_whitespace().next().map(str::to_string);
    assert!(!stdout.lines().any(|l| l.starts_with("    ") && h_of(l).as_deref() == Some("4")), "{stdout}");
    assert!(out.join("answers/lambda_star.csv").is_file());
    // `answer` prints the same answer again, from the folder alone.
    let (ok, again, err) = scara_out(&["answer".as_ref(), out.as_os_str()]);
    assert!(ok, "{err}");
    assert_eq!(again, stdout);
    // Without --quiet the run says where the summary is, and what to run next.
    let (ok, loud, stderr) = scara_out(&[
        "run".as_ref(),
        study.as_os_str(),
        "--backend".as_ref(),
        "cpu".as_ref(),
        "--force".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert!(ok, "{stderr}");
    assert!(loud.starts_with("lambda_star (calibrate)"), "{loud}");
    assert!(
        stderr.contains("summary.csv: each cell at its own [detector] setting (threshold, h = 3, λ = 5)"),
        "{stderr}"
    );
    assert!(stderr.contains("next: scara-mc answer"), "{stderr}");
    assert!(loud.lines().chain(stderr.lines()).all(|l| l.chars().count() <= scara_mc::results::text::WIDTH));
    let csv = std::fs::read_to_string(out.join("calibration.csv")).unwrap();
    assert!(csv.starts_with("target,target_value,rule,"), "{csv}");
    assert_eq!(csv.lines().count(), 1 + 3 * 7, "a row per target and h");
    // The same file as `calibrate` writes for those targets.
    let (ok, _, err) =
        scara_out(&["calibrate".as_ref(), out.as_os_str(), "--target-fa-per-hour".as_ref(), "1,10,100".as_ref()]);
    assert!(ok, "{err}");
    assert_eq!(std::fs::read_to_string(out.join("calibration.csv")).unwrap(), csv);
    // One target asked again at another confidence: the others are kept, and it says so.
    let (ok, _, err) = scara_out(&[
        "calibrate".as_ref(),
        out.as_os_str(),
        "--target-fa-per-hour".as_ref(),
        "10".as_ref(),
        "--confidence".as_ref(),
        "0.9".as_ref(),
    ]);
    assert!(ok, "{err}");
    assert!(
        err.contains("keeps the targets it had: 1 false alarms per hour (at 95 %); 100 false alarms per hour"),
        "{err}"
    );
    let kept = std::fs::read_to_string(out.join("calibration.csv")).unwrap();
    assert_eq!(kept.lines().count(), 1 + 3 * 7, "{kept}");
    let confidence_of = |target: &str| -> Vec<String> {
        kept.lines().filter(|l| l.starts_with(target)).map(|l| l.rsplit(',').next().unwrap().to_string()).collect()
    };
    assert!(confidence_of("fa_per_hour,10.0,").iter().all(|c| c == "0.9"), "{kept}");
    assert!(confidence_of("fa_per_hour,1.0,").iter().all(|c| c == "0.95"), "{kept}");
    // The report opens with the answer, before the summary.
    let (ok, _, err) = scara_out(&["report".as_ref(), out.as_os_str()]);
    assert!(ok, "{err}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let (answer, summary) = (html.find("<h2>Calibration: λ*(h)").unwrap(), html.find("<h2>Summary").unwrap());
    assert!(answer < summary, "calibration first");
    assert!(html.contains("<td>fa_per_hour</td>"), "the calibration table's rows");
    // Targets the study names instead.
    let text = evaluated().replace("step = 0.1 }", "step = 0.1 }\ntargets = { fap = [0.05] }");
    std::fs::write(&study, text).unwrap();
    let (ok, stdout, stderr) = run_quietly(&study, &out, &["--force"]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("for a false-alarm probability of 0.05 per episode: λ*"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("calibration.csv")).unwrap();
    assert!(csv.lines().skip(1).all(|l| l.starts_with("fap,0.05,")), "{csv}");
}

#[test]
fn plot_says_why_it_draws_nothing() {
    let dir = scratch("cli_plot_nothing");
    let study = dir.join("plain.toml");
    std::fs::write(&study, "[study]\nseed = 5\nreplicates = 4\nepisode = 1.5\n").unwrap();
    let out = dir.join("out");
    let (ok, _, err) = run_quietly(&study, &out, &[]);
    assert!(ok, "{err}");
    let (ok, stdout, err) = scara_out(&["plot".as_ref(), out.as_os_str()]);
    assert!(ok, "{err}");
    assert!(!out.join("answers").exists(), "a study that asks nothing has no answers folder");
    assert!(stdout.trim().is_empty(), "no figure, no power table for a fault-free study: {stdout}");
    assert!(err.contains("no figure drawn: figures need"), "{err}");
}

/// `scara-mc new` writes a study that runs as it is, for each template, and
/// refuses to replace a file without --force.
#[test]
fn each_new_study_runs_as_written() {
    let dir = scratch("cli_new");
    for template in ["trade-off", "switching", "paper"] {
        let study = dir.join(format!("{template}.toml"));
        let (ok, _, err) = scara_out(&[
            "new".as_ref(),
            study.as_os_str(),
            "--template".as_ref(),
            template.as_ref(),
            "--force".as_ref(),
        ]);
        assert!(ok && err.contains("next: scara-mc run"), "{template}: {err}");
        let (ok, _, err) = scara_out(&["new".as_ref(), study.as_os_str(), "--template".as_ref(), template.as_ref()]);
        assert!(!ok && err.contains("exists"), "{template}: {err}");
        // Fewer replicates, so the test stays short: the file itself runs as written.
        let text = std::fs::read_to_string(&study).unwrap();
        let small = with_replicates_at_most(&text, 40);
        std::fs::write(&study, small).unwrap();
        let out = dir.join(format!("out-{template}"));
        let (ok, _, err) = run_quietly(&study, &out, &["--precision", "f32", "--force"]);
        assert!(ok, "{template}: {err}");
        assert!(out.join("summary.csv").exists(), "{template}");
    }
    assert!(dir.join("out-trade-off/calibration.csv").exists(), "the trade-off template answers with λ*(h)");
}

/// The study text with `replicates = N` for every `replicates = …` line
/// (the paper's single replicate stays at most `n`).
fn with_replicates_at_most(text: &str, n: u32) -> String {
    text.lines()
        .map(|l| match l.split_once('=') {
            Some((k, v)) if k.trim() == "replicates" => {
                let old: u32 = v.split('#').next().unwrap().trim().parse().unwrap();
                format!("replicates = {}", old.min(n))
            }
            _ => l.to_string(),
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn trajectory_command_writes_a_waypoint_cycle() {
    let dir = scratch("cli_trajectory_waypoints");
    let study = dir.join("pick.toml");
    std::fs::write(
        &study,
        "[study]\nseed = 1\nepisode = 4.0\n[trajectory]\nkind = \"waypoints\"\nwaypoints = [[1.2, 0.5, 0.3], [0.7, 1.1, 0.2]]\nsegment_time = 0.7\ndwell = 0.3\n",
    )
    .unwrap();
    let output = dir.join("traj.csv");
    let st = scara().arg("trajectory").arg(&study).arg("--output").arg(&output).status().unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(&output).unwrap();
    let rows: Vec<Vec<f64>> =
        text.lines().skip(1).map(|l| l.split(',').map(|x| x.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 400);
    // Arrivals every dwell + segment_time = 1 s, alternating between the two points.
    for (k, p) in [(0, [1.2, 0.5, 0.3]), (100, [0.7, 1.1, 0.2]), (200, [1.2, 0.5, 0.3]), (320, [0.7, 1.1, 0.2])] {
        let r = &rows[k];
        assert!(
            (r[10] - p[0]).abs() < 1e-9 && (r[11] - p[1]).abs() < 1e-9 && (r[12] - p[2]).abs() < 1e-12,
            "row {k}: {r:?}"
        );
        assert!(r[4..7].iter().all(|v| v.abs() < 1e-9), "held still at row {k}");
    }
}
