//! `scara-mc report DIR`: one self-contained HTML file per study output
//! folder (summary table, every figure inline as SVG, the study file, the
//! run's metadata), readable offline in any browser.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;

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
.scroll{overflow-x:auto}";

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

fn read_csv(path: &Path) -> anyhow::Result<polars::prelude::DataFrame> {
    use polars::prelude::{CsvReadOptions, SerReader};
    CsvReadOptions::default()
        .with_has_header(true)
        .try_into_reader_with_file_path(Some(path.into()))
        .and_then(|r| r.finish())
        .with_context(|| format!("reading {}", path.display()))
}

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
    if x == 0.0 || !x.is_finite() {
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

/// Writes `DIR/report.html` and returns its path.
pub fn write_report(dir: &Path) -> anyhow::Result<PathBuf> {
    let meta_text = std::fs::read_to_string(dir.join("run.json"))
        .with_context(|| format!("{} holds no run.json", dir.display()))?;
    let meta: serde_json::Value = serde_json::from_str(&meta_text).context("parsing run.json")?;
    let study_text = std::fs::read_to_string(dir.join("study.toml")).unwrap_or_default();
    let summary = crate::results::table::read_parquet(&dir.join("summary.parquet"))?;
    let figures = plots::figures(dir)?;

    let name = meta["study"].as_str().unwrap_or("study");
    let mut h = String::new();
    write!(
        h,
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{} — scara-mc report</title><style>{STYLE}</style></head><body>",
        escape(name)
    )?;
    write!(h, "<h1>{}</h1>", escape(name))?;
    h.push_str("<table class=\"meta\">");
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
    h.push_str(&row("tool", format!("scara-mc {}", meta["version"].as_str().unwrap_or("?"))));
    h.push_str(&row("backend", meta["backend"].as_str().unwrap_or("?").to_string()));
    h.push_str(&row("adapter", adapter.unwrap_or_else(|| "– (CPU)".into())));
    h.push_str(&row("seed", num("seed")));
    h.push_str(&row("instances", num("instances")));
    h.push_str(&row("cells", num("cells")));
    h.push_str(&row("simulation time (s)", num("simulation_seconds")));
    let rate = meta.get("instance_steps_per_second").and_then(|v| v.as_f64());
    h.push_str(&row("instance-steps per second", rate.map_or("–".into(), |r| format!("{:.3} million", r / 1e6))));
    h.push_str("</table>");

    // The answer first: what calibrate and compare concluded, where they ran.
    for (file, title, what) in ANSWERS {
        let path = dir.join(file);
        if path.exists() {
            let df = read_csv(&path)?;
            write!(h, "<h2>{title}</h2><p>{what} (<code>{file}</code>).</p>")?;
            h.push_str(&html_table(&df));
        }
    }
    h.push_str("<h2>Summary</h2><p>One row per cell, at each cell's own <code>[detector]</code> setting.</p>");
    h.push_str(&html_table(&summary));

    write!(h, "<h2>Figures</h2><p>{} figures.", figures.len())?;
    if figures.is_empty() {
        h.push_str(" This study has no traces (<code>[study] trace</code>) and no h, λ or gain sweep to draw.");
    }
    h.push_str("</p>");
    for f in &figures {
        let svg = plots::svg(f)?;
        write!(
            h,
            "<figure id=\"{}\">{}<figcaption>{}</figcaption></figure>",
            escape(&f.name),
            inline_svg(&svg),
            escape(&f.title)
        )?;
    }
    let power = dir.join("power.csv");
    if power.exists() {
        h.push_str("<h2>Detection by fault magnitude</h2><p>Per case, h and λ, with 95 % Clopper–Pearson intervals (<code>power.csv</code>).</p>");
        h.push_str(&html_table(&read_csv(&power)?));
    }
    write!(h, "<h2>Study file</h2><pre>{}</pre>", escape(&study_text))?;
    write!(h, "<h2>run.json</h2><pre>{}</pre>", escape(&meta_text))?;
    h.push_str("</body></html>\n");
    let path = dir.join("report.html");
    crate::io::write_atomic(&path, h.as_bytes())?;
    Ok(path)
}
