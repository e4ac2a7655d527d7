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
    h.push_str(&row("instance-steps per second", num("instance_steps_per_second")));
    h.push_str("</table>");

    h.push_str("<h2>Summary</h2><div class=\"scroll\"><table><tr>");
    for c in summary.columns() {
        write!(h, "<th>{}</th>", escape(c.name()))?;
    }
    h.push_str("</tr>");
    for r in 0..summary.height() {
        h.push_str("<tr>");
        for c in summary.columns() {
            let v = c.get(r).map(|v| v.to_string()).unwrap_or_default();
            let v = v.trim_matches('"');
            write!(h, "<td>{}</td>", escape(if v == "null" { "–" } else { v }))?;
        }
        h.push_str("</tr>");
    }
    h.push_str("</table></div>");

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
    if dir.join("power.csv").exists() {
        h.push_str("<p>Detection probability and delay by fault magnitude, per h and λ: <code>power.csv</code> beside this file.</p>");
    }
    write!(h, "<h2>Study file</h2><pre>{}</pre>", escape(&study_text))?;
    write!(h, "<h2>run.json</h2><pre>{}</pre>", escape(&meta_text))?;
    h.push_str("</body></html>\n");
    let path = dir.join("report.html");
    crate::io::write_atomic(&path, h.as_bytes())?;
    Ok(path)
}
