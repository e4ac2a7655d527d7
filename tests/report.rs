//! Traces, figures and the HTML report of the paper's study, and the report
//! in headless Chromium (Debian's `chromium`; required under CI=true).

use std::path::Path;
use std::process::Command;

use scara_mc::runner::{RunOptions, run_study};
use scara_mc::study::Study;

use crate::repo;

fn column(df: &polars::prelude::DataFrame, name: &str) -> Vec<f64> {
    scara_mc::results::table::f64_column(df, name).unwrap().into_iter().map(|v| v.unwrap_or(f64::NAN)).collect()
}

/// Runs studies/paper.toml (every case traced) into a fresh folder.
fn paper_output(name: &str) -> std::path::PathBuf {
    let study = Study::load(&repo().join("studies/paper.toml")).unwrap();
    assert_eq!(study.trace, 1);
    let dir = crate::scratch(name);
    let opts = RunOptions { threads: 0, ..RunOptions::new(Default::default(), dir.clone()) };
    run_study(&study, &opts).unwrap();
    dir
}

#[test]
fn traces_hold_the_paper_cases_step_by_step() {
    let dir = paper_output("report_traces");
    let t = scara_mc::results::table::read_parquet(&dir.join("traces.parquet")).unwrap();
    assert_eq!(t.height(), 3 * 1000, "three cases × 1,000 steps");
    let (index, k) = (column(&t, "index"), column(&t, "k"));
    let (q1, qm1, q2, qm2) = (column(&t, "q_q1"), column(&t, "q_meas_q1"), column(&t, "q_q2"), column(&t, "q_meas_q2"));
    // Noise-free: the measurement is the truth, plus the 0.01° bias on
    // joints 1 and 2 from t = 5 s in Cases 2 and 3 (instances 1 and 2).
    let bias = 0.01f64.to_radians();
    for r in 0..t.height() {
        let faulty = index[r] >= 1.0 && k[r] >= 500.0;
        let want = if faulty { bias } else { 0.0 };
        assert!((qm1[r] - q1[r] - want).abs() < 1e-12 && (qm2[r] - q2[r] - want).abs() < 1e-12, "row {r}");
    }
    // The desired task-space position is FK of the reference joints.
    let (x_ref, q1r, q2r) = (column(&t, "x_ref"), column(&t, "q_ref_q1"), column(&t, "q_ref_q2"));
    for r in 0..t.height() {
        assert!((x_ref[r] - (q1r[r].cos() + (q1r[r] + q2r[r]).cos())).abs() < 1e-12);
    }
}

#[test]
fn plot_and_report_write_every_figure() {
    let dir = paper_output("report_figures");
    let mut files = scara_mc::results::plots::plot_dir(&dir).unwrap();
    // The power table (the study has faults), then four figures per traced
    // case, each as SVG and PNG.
    assert_eq!(files.remove(0), dir.join("power.csv"));
    assert_eq!(files.len(), 3 * 4 * 2, "{files:?}");
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        if f.extension().unwrap() == "png" {
            assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000, "{}", f.display());
        } else {
            let text = String::from_utf8(bytes).unwrap();
            assert!(text.contains("<svg") && text.contains("Case"), "{}", f.display());
        }
    }
    let report = scara_mc::results::report::write_report(&dir).unwrap();
    let html = std::fs::read_to_string(&report).unwrap();
    assert_eq!(html.matches("<figure").count(), 12);
    assert_eq!(html.matches("<svg").count(), 12);
    assert!(html.contains("seed = 2024") && html.contains("scara-mc"));
    // power.csv is shown, not only linked: a row per case that detects.
    assert!(html.contains("<h2>Detection by fault magnitude</h2>"));
    assert!(html.contains("<td>Case 2</td>") && html.contains("<td>Case 3</td>"), "cases kept apart");
    check_in_chromium(&report, 12);
}

/// Loads the report in headless Chromium: no console errors, every figure
/// in the rendered page, a non-blank screenshot.
fn check_in_chromium(report: &Path, figures: usize) {
    let Some(browser) =
        ["chromium", "chromium-browser"].into_iter().find(|b| Command::new(b).arg("--version").output().is_ok())
    else {
        assert!(std::env::var("CI").map_or(true, |v| v != "true"), "CI=true and no chromium to check the report in");
        eprintln!("skipping the browser check: no chromium");
        return;
    };
    let url = format!("file://{}", report.canonicalize().unwrap().display());
    let shot = report.with_file_name("report.png");
    let base = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr", "--v=0"];
    let dom = Command::new(browser).args(base).arg("--dump-dom").arg(&url).output().unwrap();
    let stderr = String::from_utf8_lossy(&dom.stderr);
    assert!(dom.status.success(), "{stderr}");
    let console: Vec<&str> = stderr.lines().filter(|l| l.contains("CONSOLE")).collect();
    assert!(console.is_empty(), "console messages: {console:?}");
    let page = String::from_utf8_lossy(&dom.stdout);
    assert_eq!(page.matches("<figure").count(), figures);
    assert_eq!(page.matches("<svg").count(), figures);
    let shot_run = Command::new(browser)
        .args(base)
        .arg(format!("--screenshot={}", shot.display()))
        .arg("--window-size=1400,3000")
        .arg(&url)
        .output()
        .unwrap();
    assert!(shot_run.status.success(), "{}", String::from_utf8_lossy(&shot_run.stderr));
    let png = std::fs::read(&shot).unwrap();
    assert!(png.starts_with(b"\x89PNG") && png.len() > 50_000, "screenshot of {} bytes", png.len());
}
