//! `scara-mc report DIR`: one self-contained HTML file per study output
//! folder, readable offline in any browser, in the order a reader asks:
//! what the study asked; its answer (calibration.csv, compare.csv and the
//! matched false-alarm figures, where they exist); the run; the summary in
//! sections with plain names, units and intervals; the other figures and
//! power.csv; then every raw column, the study file and run.json.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;

use crate::results::ledger::{self, Check, Inputs};
use crate::results::plots;

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// The SVG element itself, without an XML prolog.
fn inline_svg(svg: &str) -> &str {
    svg.find("<svg").map_or(svg, |i| &svg[i..])
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;color:#222;max-width:1800px}\
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}\
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}.meta td{text-align:left}\
figure{margin:1.5em 0}figure svg{max-width:100%;height:auto;border:1px solid #eee}\
figcaption{font-size:14px;color:#444}pre{background:#f7f7f7;padding:1em;overflow:auto}\
.scroll{overflow-x:auto}pre.answer{font-size:12px;line-height:1.25;max-height:36em}";

/// The summary's sections: (heading, [(plain name, column, has an interval)]).
type Section = (&'static str, &'static [(&'static str, &'static str, bool)]);
const SECTIONS: [Section; 4] = [
    (
        "False alarms",
        &[
            ("runs", "n_runs", false),
            ("P(false alarm) per episode", "false_alarm_prob", true),
            ("false alarms per hour", "false_alarms_per_hour", true),
            ("median time to a false alarm (s)", "fa_km_median_s", false),
        ],
    ),
    (
        "Detection",
        &[
            ("faulty runs", "n_faulty", false),
            ("P(detect)", "detection_prob", true),
            ("excess P(alarm in time)", "excess_detection_prob", true),
            ("mean delay (s)", "delay_mean", true),
            ("p95 delay (s)", "delay_p95", true),
            ("isolation accuracy", "isolation_accuracy", false),
        ],
    ),
    (
        "Tracking",
        &[
            ("RMS error before the fault (mm)", "rms_err_pre_xyz_mean", false),
            ("RMS error after the fault (mm)", "rms_err_post_xyz_mean", false),
            ("peak error after the fault (mm)", "max_err_post_xyz_mean", false),
            ("RMS measured error after the fault (mm)", "rms_meas_err_post_xyz_mean", false),
        ],
    ),
    (
        "Torque",
        &[
            ("RMS torque, joint 1 (N·m)", "tau_rms_q1_mean", false),
            ("peak torque, joint 1 (N·m)", "tau_peak_q1_mean", false),
            ("torque total variation, joint 1 (N·m)", "tau_tv_q1_mean", false),
        ],
    ),
];

/// The cell columns that say which cell a row is: case and the swept fields.
fn identity_columns(summary: &polars::prelude::DataFrame) -> Vec<String> {
    let names: Vec<String> = summary.get_column_names().iter().map(|c| c.to_string()).collect();
    names.into_iter().filter(|n| n == "case" || n.contains('.')).collect()
}

/// One section of the summary: the cells' identity, then each column in
/// its unit, to the digits its interval supports.
fn section_table(
    summary: &polars::prelude::DataFrame,
    title: &str,
    columns: &[(&str, &str, bool)],
) -> anyhow::Result<String> {
    use crate::results::table::{f64_column, strs};
    let ids = identity_columns(summary);
    let id_values: Vec<Vec<String>> = ids.iter().map(|c| strs(summary, c)).collect::<anyhow::Result<_>>()?;
    let present: Vec<&(&str, &str, bool)> = columns.iter().filter(|(_, c, _)| summary.column(c).is_ok()).collect();
    let mut h = format!("<h3>{}</h3><div class=\"scroll\"><table><tr>", escape(title));
    for c in ids.iter().map(String::as_str).chain(present.iter().map(|(n, _, _)| *n)) {
        h += &format!("<th>{}</th>", escape(c));
    }
    h.push_str("</tr>");
    let mut values = Vec::new();
    for (_, c, interval) in &present {
        let get = |n: &str| f64_column(summary, n).unwrap_or_else(|_| vec![None; summary.height()]);
        let (lo, hi) =
            if *interval { (get(&format!("{c}_lo")), get(&format!("{c}_hi"))) } else { (Vec::new(), Vec::new()) };
        values.push((crate::results::units::shown(c), get(c), lo, hi));
    }
    for r in 0..summary.height() {
        h.push_str("<tr>");
        for v in &id_values {
            h += &format!("<td>{}</td>", escape(&v[r]));
        }
        for ((_, c, _), (shown, m, lo, hi)) in present.iter().zip(&values) {
            let text = match (m[r], lo.get(r).copied().flatten(), hi.get(r).copied().flatten()) {
                (None, ..) => "–".to_string(),
                (Some(x), Some(a), Some(b)) => with_interval(x, a, b, shown.scale, c.starts_with("delay")),
                (Some(x), ..) => significant(x * shown.scale),
            };
            h += &format!("<td>{}</td>", escape(&text));
        }
        h.push_str("</tr>");
    }
    h.push_str("</table></div>");
    Ok(h)
}

/// "x [lo, hi]" in a column's unit (values × `scale`), to the digits the
/// interval supports; a positive quantity's (a delay's) lower end is cut
/// at zero.
fn with_interval(x: f64, lo: f64, hi: f64, scale: f64, positive: bool) -> String {
    let lo = if positive { lo.max(0.0) } else { lo };
    let d = crate::results::units::decimals_for((hi - lo) * scale);
    format!("{:.d$} [{:.d$}, {:.d$}]", x * scale, lo * scale, hi * scale)
}

/// What the study asked, in words: its cells, cases and sweep, replicates.
fn what_was_asked(summary: &polars::prelude::DataFrame, meta: &serde_json::Value) -> anyhow::Result<String> {
    let distinct = |c: &str| -> anyhow::Result<Vec<String>> {
        let mut v: Vec<String> = Vec::new();
        for x in crate::results::table::strs(summary, c)? {
            if !v.contains(&x) {
                v.push(x);
            }
        }
        Ok(v)
    };
    let cases = distinct("case")?;
    let mut parts = Vec::new();
    if cases.len() > 1 || cases.first().is_some_and(|c| c != "base") {
        parts.push(format!("{} case{} ({})", cases.len(), if cases.len() == 1 { "" } else { "s" }, cases.join(", ")));
    }
    for f in identity_columns(summary).into_iter().filter(|c| c != "case") {
        parts.push(format!("{f} ∈ {{{}}}", distinct(&f)?.join(", ")));
    }
    let per_cell = meta["instances"].as_u64().zip(meta["cells"].as_u64()).map(|(i, c)| i / c.max(1));
    Ok(format!(
        "{} cells{}{}.",
        summary.height(),
        if parts.is_empty() { String::new() } else { format!(": {}", parts.join(" × ")) },
        per_cell.map_or(String::new(), |r| format!(", {r} run{} each", if r == 1 { "" } else { "s" }))
    ))
}

/// Tables that answer the study's question, shown before the summary when
/// their command has run: (file, heading, what it holds).
const ANSWERS: [(&str, &str, &str); 2] = [
    (
        "calibration.csv",
        "Calibration: λ*(h) for each false-alarm target",
        "The smallest evaluated threshold whose one-sided upper bound meets each target, and detection at it, with 95 % intervals",
    ),
    ("compare.csv", "Paired comparison", "B − A replicate by replicate, with 95 % t and bootstrap intervals"),
];

/// A value as a reader wants it: numbers to four significant digits, nulls as –.
fn cell_text(v: polars::prelude::AnyValue) -> String {
    use polars::prelude::AnyValue;
    match v {
        AnyValue::Null => "–".into(),
        AnyValue::Float64(x) => significant(x),
        AnyValue::Float32(x) => significant(x as f64),
        other => other.to_string().trim_matches('"').to_string(),
    }
}

fn significant(x: f64) -> String {
    // Counts and other whole numbers as they are.
    if x == 0.0 || !x.is_finite() || (x.fract() == 0.0 && x.abs() < 1e9) {
        return x.to_string();
    }
    let magnitude = x.abs().log10().floor() as i32;
    if !(-4..6).contains(&magnitude) {
        return format!("{x:.3e}");
    }
    format!("{x:.*}", (3 - magnitude).max(0) as usize)
}

fn html_table(df: &polars::prelude::DataFrame) -> String {
    let mut h = String::from("<div class=\"scroll\"><table><tr>");
    for c in df.columns() {
        h += &format!("<th>{}</th>", escape(c.name()));
    }
    h.push_str("</tr>");
    for r in 0..df.height() {
        h.push_str("<tr>");
        for c in df.columns() {
            let v = c.get(r).map(cell_text).unwrap_or_default();
            h += &format!("<td>{}</td>", escape(&v));
        }
        h.push_str("</tr>");
    }
    h.push_str("</table></div>");
    h
}

/// calibration.csv as a reader wants it: per target, group and h (h = 1,
/// 2, 3, 5, 10 where more are evaluated), λ*, the false-alarm bound and,
/// per faulty case, detection, excess in-time detection and mean delay
/// with their intervals.
fn calibration_html(df: &polars::prelude::DataFrame) -> anyhow::Result<String> {
    use crate::results::calibrate::{h_remark, shown_h};
    use crate::results::table::{f64s, strs};
    let names: Vec<String> = df.get_column_names().iter().map(|c| c.to_string()).collect();
    let (a, b) = (names.iter().position(|c| c == "target_value"), names.iter().position(|c| c == "rule"));
    let groups: Vec<String> = match (a, b) {
        (Some(a), Some(b)) if a < b => names[a + 1..b].to_vec(),
        _ => Vec::new(),
    };
    let group_values: Vec<Vec<String>> = groups.iter().map(|g| strs(df, g)).collect::<anyhow::Result<_>>()?;
    let (target, value, case, h) =
        (strs(df, "target")?, f64s(df, "target_value")?, strs(df, "fault_case")?, f64s(df, "h")?);
    let num = |n: &str| f64s(df, n);
    let (star, fa_hi) = (num("lambda_star")?, num("false_alarms_per_hour_hi")?);
    let and_interval = |n: &str| -> anyhow::Result<[Vec<Option<f64>>; 3]> {
        Ok([num(n)?, num(&format!("{n}_lo"))?, num(&format!("{n}_hi"))?])
    };
    let cols = [
        ("P(detect)", and_interval("detection_prob")?),
        ("excess P(in time)", and_interval("excess_detection_prob")?),
        ("mean delay (s)", and_interval("delay_mean")?),
    ];
    let mut every_h: Vec<u32> = h.iter().flatten().map(|&x| x as u32).collect();
    every_h.sort_unstable();
    every_h.dedup();
    let hs = shown_h(&every_h);
    let mut out = String::from("<div class=\"scroll\"><table><tr><th>target</th>");
    for g in &groups {
        out += &format!("<th>{}</th>", escape(g));
    }
    out += "<th>h</th><th>λ*</th><th>false alarms per hour (95 % bound)</th><th>fault</th>";
    for (c, _) in &cols {
        out += &format!("<th>{c}</th>");
    }
    out.push_str("</tr>");
    for r in 0..df.height() {
        if h[r].is_some_and(|x| !hs.contains(&(x as u32))) {
            continue;
        }
        let tv = value[r].map_or("?".into(), |v| v.to_string());
        let t = if target[r] == "fap" { format!("P(FA) ≤ {tv} per episode") } else { format!("{tv} per hour") };
        out += &format!("<tr><td>{}</td>", escape(&t));
        for g in &group_values {
            out += &format!("<td>{}</td>", escape(&g[r]));
        }
        let opt = |v: Option<f64>| v.map_or("–".to_string(), significant);
        out += &format!(
            "<td>{}</td><td>{}</td><td>{}</td><td>{}</td>",
            h[r].map_or("–".into(), |x| (x as u64).to_string()),
            opt(star[r]),
            opt(fa_hi[r]),
            escape(&case[r])
        );
        for (c, [m, lo, hi]) in &cols {
            let text = match (m[r], lo[r], hi[r]) {
                (Some(x), Some(a), Some(b)) => with_interval(x, a, b, 1.0, c.contains("delay")),
                (Some(x), ..) => significant(x),
                _ => "–".into(),
            };
            out += &format!("<td>{}</td>", escape(&text));
        }
        out.push_str("</tr>");
    }
    out.push_str("</table></div>");
    if let Some(remark) = h_remark(&hs, &every_h) {
        out += &format!("<p>{remark}; every h is in the full table below.</p>");
    }
    Ok(out)
}

/// The run's metadata: tool, backend, adapter, seed, sizes, speed.
fn meta_table(meta: &serde_json::Value) -> String {
    let adapter = meta.get("adapter").map(|a| {
        format!(
            "{} ({}, {}; {})",
            a["name"].as_str().unwrap_or(""),
            a["backend"].as_str().unwrap_or(""),
            a["device_type"].as_str().unwrap_or(""),
            a["driver"].as_str().unwrap_or("")
        )
    });
    let row = |k: &str, v: String| format!("<tr><th>{}</th><td>{}</td></tr>", escape(k), escape(&v));
    let num = |k: &str| meta.get(k).map(|v| v.to_string()).unwrap_or_else(|| "–".into());
    let rate = meta.get("instance_steps_per_second").and_then(|v| v.as_f64());
    let mut h = String::from("<h2>The run</h2><table class=\"meta\">");
    h += &row("tool", format!("scara-mc {}", meta["version"].as_str().unwrap_or("?")));
    h += &row("backend", meta["backend"].as_str().unwrap_or("?").to_string());
    h += &row("adapter", adapter.unwrap_or_else(|| "– (CPU)".into()));
    h += &row("seed", num("seed"));
    h += &row("instances", num("instances"));
    h += &row("cells", num("cells"));
    h += &row("simulation time (s)", meta["simulation_seconds"].as_f64().map_or("–".into(), |t| format!("{t:.2}")));
    h += &row("instance-steps per second", rate.map_or("–".into(), |r| format!("{:.3} million", r / 1e6)));
    h.push_str("</table>");
    h
}

fn figure_html(f: &plots::Figure) -> anyhow::Result<String> {
    let svg = plots::svg(f)?;
    Ok(format!(
        "<figure id=\"{}\">{}<figcaption>{}</figcaption></figure>",
        escape(&f.name),
        inline_svg(&svg),
        escape(&f.title)
    ))
}

/// The figures that answer a one-pass evaluation: detection at λ*(h)
/// against the false-alarm target.
fn answers_a_question(f: &plots::Figure) -> bool {
    f.name.starts_with("matched_false_alarms")
}

/// Writes `DIR/report.html` and returns its path: what was asked, the
/// answer (calibration, comparisons, the matched figures), the run, the
/// summary in sections, the other figures and tables, then every raw column.
pub fn write_report(dir: &Path) -> anyhow::Result<PathBuf> {
    write_report_with(dir, Check::Verify)
}

/// [`write_report`], its inputs (every file it shows or draws from) checked
/// against the folder's ledger first, or not (`Check::Trust`: the report
/// then says so at its top); report.html is recorded in the ledger.
pub fn write_report_with(dir: &Path, check: Check) -> anyhow::Result<PathBuf> {
    let answered = answer_files(dir);
    let printed: Vec<String> = answered.iter().map(|f| f.replace(".csv", ".txt")).collect();
    let names: Vec<&str> = plots::INPUTS
        .into_iter()
        .chain(ANSWERS.map(|a| a.0))
        .chain(["power.csv", crate::results::folder::ROUNDS])
        .chain(answered.iter().map(String::as_str))
        .chain(printed.iter().map(String::as_str))
        .collect();
    let mut inputs = Inputs::open(dir, &names, check)?;
    let path = ledger::guarded(dir, || report_html(dir, &inputs))?;
    inputs.record(std::slice::from_ref(&path), "report")?;
    Ok(path)
}

/// The answers the folder's ledger lists (`answers/NAME.csv`), in the
/// order the study asks its questions where it can be read, else by name.
fn answer_files(dir: &Path) -> Vec<String> {
    let listed: Vec<String> = crate::results::folder::Manifest::load(dir)
        .map(|m| m.published.keys().filter(|k| k.starts_with("answers/") && k.ends_with(".csv")).cloned().collect())
        .unwrap_or_default();
    let asked = questions(dir);
    let mut out: Vec<String> =
        asked.iter().map(|q| format!("answers/{}.csv", q.name)).filter(|f| listed.contains(f)).collect();
    let rest: Vec<String> = listed.into_iter().filter(|f| !out.contains(f)).collect();
    out.extend(rest);
    out
}

/// The questions of the folder's study.toml (none where it does not read).
fn questions(dir: &Path) -> Vec<crate::study::questions::Question> {
    let text = crate::io::read_input_text(&dir.join("study.toml"), crate::io::MAX_STUDY_BYTES).unwrap_or_default();
    crate::study::Study::questions_in(&text, "study.toml").unwrap_or_default()
}

/// Which of an answer's intervals hold at every look (docs/MODEL.md §11.5.1).
const ANYTIME_VALID: &str = "Columns named <code>…_cs_lo</code> and <code>…_cs_hi</code> are anytime-valid \
    confidence sequences: they cover at their level at every look at once, so they stay valid however often the \
    table was looked at and wherever the run stopped. The other intervals (<code>_lo</code>, <code>_hi</code>) are \
    fixed-n: valid for one look at a sample size fixed in advance.";

/// A `stop = "when_answered"` run's looks (rounds.json): where it stopped,
/// whether every decision was settled, and each look's count.
fn rounds_html(dir: &Path) -> anyhow::Result<String> {
    let path = dir.join(crate::results::folder::ROUNDS);
    let Ok(text) = crate::io::read_input_text(&path, crate::io::MAX_TABLE_BYTES) else { return Ok(String::new()) };
    let r: serde_json::Value = serde_json::from_str(&text).context("parsing rounds.json")?;
    let n = |v: &serde_json::Value| v.as_u64().map_or("-".to_string(), |x| x.to_string());
    let looks = r["looks"].as_array().cloned().unwrap_or_default();
    let verdict = match r["all_settled"].as_bool() {
        Some(true) => "every decision settled",
        _ => "not every decision settled; the open ones are listed in the last look",
    };
    let mut h = String::new();
    write!(
        h,
        "<h2>Stopped when answered</h2><p>A sequential run (<code>stop = \"when_answered\"</code>): stopped at {} \
         of at most {} replicates per cell after {} looks, {verdict}; {} replicates per cell were run over its \
         rounds (<code>rounds.json</code>). Its decisions are taken on anytime-valid sequences, so they hold at \
         their level although the run looked after every round.</p>",
        n(&r["stopped_at_replicates"]),
        n(&r["max_replicates"]),
        looks.len(),
        n(&r["replicates_run"]),
    )?;
    h.push_str(
        "<table><tr><th>replicates per cell</th><th>decisions settled</th><th>expected stop</th><th>seconds</th></tr>",
    );
    for l in &looks {
        write!(
            h,
            "<tr><td>{}</td><td>{} of {}</td><td>{}</td><td>{:.1}</td></tr>",
            n(&l["replicates"]),
            n(&l["settled"]),
            n(&l["decisions"]),
            l["expected_replicates"].as_f64().map_or("none at the rates seen".to_string(), |e| format!("{e:.0}")),
            l["seconds"].as_f64().unwrap_or(f64::NAN)
        )?;
    }
    h.push_str("</table>");
    if let Some(open) = looks.last().and_then(|l| l["open"].as_array()).filter(|o| !o.is_empty()) {
        let items: Vec<String> =
            open.iter().filter_map(|o| o.as_str()).map(|o| format!("<li>{}</li>", escape(o))).collect();
        write!(h, "<p>Not settled at the last look:</p><ul>{}</ul>", items.join(""))?;
    }
    Ok(h)
}

/// The rows an answer's table shows before the rest are folded away.
const ANSWER_ROWS: usize = 25;

/// Each question with its answer table (the first [`ANSWER_ROWS`] rows, the
/// rest folded), first in the report.
fn answers_html(dir: &Path) -> anyhow::Result<String> {
    let asked = questions(dir);
    let mut h = String::new();
    for file in answer_files(dir) {
        let name = file.trim_start_matches("answers/").trim_end_matches(".csv");
        let df = crate::results::table::read_csv(&dir.join(&file))?;
        if !h.contains(ANYTIME_VALID) && df.get_column_names().iter().any(|c| c.contains("_cs_")) {
            write!(h, "<p>{ANYTIME_VALID}</p>")?;
        }
        let what = asked.iter().find(|q| q.name == name).map(crate::results::answers::describe).unwrap_or_default();
        write!(h, "<h2>Question: {}</h2><p>{}.</p>", escape(name), escape(&what))?;
        // The answer as `run` printed it, then its table (the first rows, folded).
        let printed = dir.join(&file).with_extension("txt");
        if let Ok(text) = crate::io::read_input_text(&printed, crate::io::MAX_TABLE_BYTES) {
            write!(h, "<pre class=\"answer\">{}</pre>", escape(&text))?;
        }
        write!(
            h,
            "<details><summary>the table (<code>{}</code>, {} rows; the first {ANSWER_ROWS} here)</summary>{}</details>",
            escape(&file),
            df.height(),
            html_table(&df.head(Some(ANSWER_ROWS)))
        )?;
    }
    Ok(h)
}

/// The study file as the report shows it: the text that ran, or a note
/// where the folder's study.toml no longer hashes to it.
fn study_text(dir: &Path) -> String {
    let text = crate::io::read_input_text(&dir.join("study.toml"), crate::io::MAX_STUDY_BYTES).unwrap_or_default();
    let ran = crate::results::folder::Manifest::load(dir).map(|m| m.study_sha256).unwrap_or_default();
    match crate::checksum::sha256(text.as_bytes()) == ran {
        true => text,
        false => format!(
            "(study.toml is not the text that ran: its SHA-256 is not the manifest's {ran}; it was edited since, or is missing)\n\n{text}"
        ),
    }
}

fn report_html(dir: &Path, inputs: &Inputs) -> anyhow::Result<PathBuf> {
    let meta_text = std::fs::read_to_string(dir.join("run.json"))
        .with_context(|| format!("{} holds no run.json", dir.display()))?;
    let meta: serde_json::Value = serde_json::from_str(&meta_text).context("parsing run.json")?;
    let study_text = study_text(dir);
    let summary = crate::results::table::read_parquet(&dir.join("summary.parquet"))?;
    let figures = plots::figures_of(dir, &crate::results::table::CellTable::read(dir)?)?;

    let name = meta["study"].as_str().unwrap_or("study");
    let mut h = String::new();
    write!(
        h,
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{} — scara-mc report</title><style>{STYLE}</style></head><body>",
        escape(name)
    )?;
    write!(h, "<h1>{}</h1>", escape(name))?;
    if inputs.unverified() {
        h.push_str("<p class=\"unverified\"><strong>Unverified:</strong> written with <code>--no-verify</code> from files that were not checked against the folder's manifest; they may be damaged or edited (<code>scara-mc verify</code> checks them).</p>");
    }
    write!(h, "<p>{}</p>", escape(&what_was_asked(&summary, &meta)?))?;
    // Who lost control comes first, as `run` says it.
    let lost = crate::results::aggregate::loss_of_control_lines(&summary)?;
    if !lost.is_empty() {
        write!(h, "<h2>Loss of control</h2><pre class=\"answer\">{}</pre>", escape(&lost.join("\n")))?;
    }
    h.push_str(&answers_html(dir)?);
    h.push_str(&rounds_html(dir)?);
    for (file, title, what) in ANSWERS {
        let path = dir.join(file);
        if path.exists() {
            let df = crate::results::table::read_csv(&path)?;
            write!(h, "<h2>{title}</h2><p>{what} (<code>{file}</code>).</p>")?;
            if file == "calibration.csv" {
                h.push_str(&calibration_html(&df)?);
                h.push_str("<details><summary>every row and column of calibration.csv</summary>");
            }
            h.push_str(&html_table(&df));
            if file == "calibration.csv" {
                h.push_str("</details>");
            }
        }
    }
    for f in figures.iter().filter(|f| answers_a_question(f)) {
        h.push_str(&figure_html(f)?);
    }
    h.push_str(&meta_table(&meta));
    h.push_str("<h2>Summary</h2><p>One row per cell, at each cell's own <code>[detector]</code> setting, with 95 % intervals; every column, unscaled, is at the end and in <code>summary.csv</code>.</p>");
    for (title, columns) in SECTIONS {
        h.push_str(&section_table(&summary, title, columns)?);
    }
    let rest: Vec<&plots::Figure> = figures.iter().filter(|f| !answers_a_question(f)).collect();
    write!(h, "<h2>Figures</h2><p>{} figures.", figures.len())?;
    if figures.is_empty() {
        write!(h, " No figure: {}.", escape(plots::WHAT_FIGURES_NEED))?;
    }
    h.push_str("</p>");
    for f in rest {
        h.push_str(&figure_html(f)?);
    }
    let power = dir.join("power.csv");
    if power.exists() {
        h.push_str("<h2>Detection by fault magnitude</h2><p>Per case, h and λ, with 95 % Clopper–Pearson intervals (<code>power.csv</code>).");
        if let Some(n) = crate::results::table::RunColumns::sample(dir) {
            write!(h, " From the sample runs.parquet keeps, each cell's first {n} replicates, not every run.")?;
        }
        h.push_str("</p>");
        h.push_str(&html_table(&crate::results::table::read_csv(&power)?));
    }
    h.push_str("<h2>Every summary column</h2><details><summary>summary.csv as written (SI units)</summary>");
    h.push_str(&html_table(&summary));
    h.push_str("</details>");
    write!(h, "<h2>Study file</h2><pre>{}</pre>", escape(&study_text))?;
    write!(h, "<h2>run.json</h2><pre>{}</pre>", escape(&meta_text))?;
    h.push_str("</body></html>\n");
    let path = dir.join("report.html");
    crate::io::write_atomic(&path, h.as_bytes())?;
    Ok(path)
}
