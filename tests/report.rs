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
            // The embedded font draws no combining accent: σ̂ would read σˆ.
            assert!(!text.contains('\u{302}') && !text.contains('ˆ'), "{}: a combining circumflex", f.display());
            assert!(text.contains("t (s)"), "{}: the time axis and its unit", f.display());
            legends_beside_the_data(&text, if f.to_string_lossy().contains("_task") { 2 } else { 3 });
        }
    }
    // The path at one scale on both axes; beside it the errors, with the onset marked
    // where there is a fault (Case 2, t_f = 5 s) and not where there is none (Case 1).
    let figures = scara_mc::results::plots::figures(&dir).unwrap();
    let task = |name: &str| figures.iter().find(|f| f.name == name).unwrap_or_else(|| panic!("{name}"));
    let labels = |f: &scara_mc::results::plots::Figure| -> Vec<String> {
        f.panels[1].lines.iter().filter_map(|l| l.label.clone()).collect()
    };
    let faulty = task("trace__Case_2__i1_task");
    assert!(faulty.panels[0].equal_axes && faulty.panels[0].lines.len() == 2);
    assert!(labels(faulty).contains(&"fault onset, t = 5.00 s".to_string()), "{:?}", labels(faulty));
    assert!(labels(faulty).iter().any(|l| l == "MLP prediction − true"));
    assert!(!labels(task("trace__Case_1__i0_task")).iter().any(|l| l.starts_with("fault onset")));
    // Named by the cell and instance they show; no literal underscore in a label.
    let residual = std::fs::read_to_string(dir.join("figures/trace__Case_2__i1_residual.svg")).unwrap();
    assert!(residual.contains("threshold ±λ · estimated σ") && residual.contains("r (rad/s)"), "{residual}");
    assert!(!residual.contains("σ_r"), "{residual}");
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

/// The texts of an SVG's `<text>` elements, with their x (plotters writes
/// each text on its own line).
fn svg_texts(svg: &str) -> Vec<(f64, String)> {
    let mut out = Vec::new();
    let mut lines = svg.lines();
    while let Some(l) = lines.next() {
        if let Some(rest) = l.strip_prefix("<text x=\"") {
            let x: f64 = rest[..rest.find('"').unwrap()].parse().unwrap();
            out.push((x, lines.next().unwrap_or_default().to_string()));
        }
    }
    out
}

/// Every legend entry ("h = …", the keys) of an SVG of `columns` panels a
/// row lies in a panel's legend column, right of its 560-pixel plotting area.
fn legends_beside_the_data(svg: &str, columns: usize) {
    let width: f64 = {
        let at = svg.find("width=\"").unwrap() + 7;
        svg[at..at + svg[at..].find('"').unwrap()].parse().unwrap()
    };
    let cell = width / columns as f64;
    let keys =
        ["residual", "desired", "true", "MLP prediction", "true error", "τ commanded", "threshold ±λ · estimated σ_r"];
    let prefixes = ["h = ", "first alarm", "no false alarm", "measured"];
    let mut seen = 0;
    for (x, text) in svg_texts(svg) {
        if keys.contains(&text.as_str()) || prefixes.iter().any(|k| text.starts_with(k)) {
            assert!(x % cell >= 560.0, "legend text {text:?} at x = {x} overlaps a plotting area ({cell} px a panel)");
            seen += 1;
        }
    }
    assert!(seen > 0, "no legend entry found");
}

/// A one-pass evaluation of seven h with too short a fault-free exposure for
/// the small targets: the figures a reviewer reads.
#[test]
fn evaluation_figures_read_as_drawn() {
    use scara_mc::results::plots::{Style, figures, svg};
    let dir = crate::scratch("report_evaluation_figures");
    let text = r#"
[study]
seed = 2718
replicates = 400
episode = 1.5
[residual]
generator = "iid"
[controller]
switching = "never"
[fault]
joints = { one_of = [1, 2, 3] }
onset = { uniform = [0.8, 1.2] }
[[case]]
name = "fault-free"
fault.type = "none"
[[case]]
name = "bias"
fault.type = "bias"
fault.magnitude = 1e-3
[evaluate]
h = [1, 2, 3, 4, 5, 6, 7]
lambda = { from = 1.0, to = 4.5, step = 0.5 }
"#;
    let (out, _) = crate::support::run_study_text(&dir, "s.toml", text);
    let figs = figures(&out).unwrap();
    let mut titles: Vec<&str> = figs.iter().map(|f| f.title.as_str()).collect();
    titles.sort();
    titles.dedup();
    assert_eq!(titles.len(), figs.len(), "one caption per figure: {titles:?}");
    let matched = figs.iter().find(|f| f.name == "matched_false_alarms").expect("the matched figure");
    assert_eq!(matched.panels.len(), 3);
    for p in &matched.panels {
        // The headline h of seven evaluated, intervals as bands.
        let h: Vec<&str> = p
            .lines
            .iter()
            .filter_map(|l| l.label.as_deref())
            .filter(|l| l.starts_with("h = "))
            .map(|l| l.split(" (").next().unwrap())
            .collect();
        assert_eq!(h, ["h = 1", "h = 2", "h = 3", "h = 5"], "{}", p.title);
        // Intervals are bands; the only dashed line is a mean of few delays, and it says so.
        let thin = |l: &&scara_mc::results::plots::Line| l.label.as_deref().is_some_and(|s| s.contains("dashed: < 5"));
        assert!(p.lines.iter().filter(|l| l.style == Style::Dashed).all(|l| thin(&l)), "{}: dashed intervals", p.title);
        assert!(p.lines.iter().any(|l| l.style == Style::Band), "{}: no band", p.title);
        assert!(p.remarks.iter().any(|r| r.contains("h = 1, 2, 3, 5 shown of 7")), "{:?}", p.remarks);
        // 400 episodes of 1.5 s cannot show 1 false alarm per hour: the x
        // range starts where λ* exists, and says what it leaves out.
        let (lo, hi) = p.x_range.expect("an x range");
        assert!(lo > 1.0 && hi <= 1000.0, "{lo}..{hi}");
        assert!(p.remarks.iter().any(|r| r.starts_with("not drawn: targets 0.1, 0.2")), "{:?}", p.remarks);
        assert_eq!(p.x.label, "false-alarm target (per hour)");
        if p.title.contains("mean delay") {
            assert_eq!(p.y.label, "mean detection delay (s)");
            for l in p.lines.iter().filter(|l| l.style == Style::Band) {
                assert!(l.points.iter().all(|q| q.1 >= 0.0), "a delay band below 0: {:?}", l.points);
            }
        }
    }
    let text = svg(matched).unwrap();
    let entries: Vec<String> =
        svg_texts(&text).into_iter().map(|t| t.1).filter(|t| t.starts_with("h = ") && !t.contains(',')).collect();
    assert!(entries.len() <= 5 * 3, "{entries:?}");
    legends_beside_the_data(&text, 3);
    let per_episode = figs.iter().find(|f| f.name == "false_alarms_vs_lambda").expect("the per-episode figure");
    let p = &per_episode.panels[0];
    assert_eq!(p.y.label, "false-alarm probability per episode");
    assert_eq!(p.x.label, "λ (in units of the residual's estimated spread σ)");
    // The hollow marker, and its key, mean one thing.
    let hollow: Vec<&str> =
        p.lines.iter().filter(|l| l.style == Style::Hollow).filter_map(|l| l.label.as_deref()).collect();
    assert_eq!(hollow, ["no false alarm seen: drawn at the 95 % upper bound"]);
    let text = svg(per_episode).unwrap();
    assert!(!text.contains('\u{302}') && text.contains("false-alarm probability per episode"));
    legends_beside_the_data(&text, 1);
}
