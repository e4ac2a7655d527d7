//! Figures of a study's output folder, as SVG and PNG (plotters): traces
//! (the paper's Figs. 3–13 counterparts), the detector's operating
//! characteristic with the analytic i.i.d. baseline, power curves, and the
//! gain trade-off. Each figure is built as data ([`Figure`]) first, so the
//! report can embed the same figures.
//!
//! Drawing conventions, the same in every figure: each panel's legend sits
//! in a column to the right of its plotting area (never over the data); a
//! filled circle is a measured value, a hollow ▽ a setting with no false
//! alarm seen, drawn at its 95 % upper bound; an interval is a shaded band
//! (or a bar where it has one point); a non-negative quantity's interval
//! stops at 0, and a log axis drops values that are not positive.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use polars::prelude::*;

use crate::Real;
use crate::model::CONTROL_PERIOD;
use crate::results::calibrate::{h_remark, shown_h};
use crate::results::detection::DETECTION;
use crate::results::ledger::{self, Check, Inputs};
use crate::results::stats::{expected_run_length, normal_sf, sorted_distinct};
use crate::results::table::{CellTable, RunColumns, bools, f64s, strs};

/// How a line is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Style {
    Solid,
    Dashed,
    /// Filled markers joined by a line.
    LineMarkers,
    /// Filled markers: measured values.
    Markers,
    /// Hollow ▽ markers: no event seen, drawn at the 95 % upper bound.
    Hollow,
    /// A shaded interval: `points` run along its lower end in x order, then
    /// back along its upper end.
    Band,
}

#[derive(Clone, Debug)]
pub struct Line {
    pub label: Option<String>,
    pub points: Vec<(f64, f64)>,
    pub color: usize,
    pub style: Style,
}

impl Line {
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>, color: usize, style: Style) -> Line {
        Line { label: Some(label.into()), points, color, style }
    }
    fn unlabelled(points: Vec<(f64, f64)>, color: usize, style: Style) -> Line {
        Line { label: None, points, color, style }
    }
    /// A legend entry only (no data), in the neutral colour.
    fn key(label: impl Into<String>, style: Style) -> Line {
        Line::new(label, Vec::new(), NEUTRAL, style)
    }
}

#[derive(Clone, Debug)]
pub struct Axis {
    pub label: String,
    pub log: bool,
}

fn lin(label: &str) -> Axis {
    Axis { label: label.into(), log: false }
}
fn log(label: &str) -> Axis {
    Axis { label: label.into(), log: true }
}

/// λ's unit in figure text. The embedded font does not place combining
/// accents (σ̂ draws as σˆ), so the estimate is spelt out.
const LAMBDA_AXIS: &str = "λ (in units of the residual's estimated spread σ)";

#[derive(Clone, Debug)]
pub struct Panel {
    pub title: String,
    pub x: Axis,
    pub y: Axis,
    pub lines: Vec<Line>,
    /// Text at data coordinates.
    pub notes: Vec<(f64, f64, String)>,
    /// The x range drawn (data units), where the data alone would not give
    /// the range it supports.
    pub x_range: Option<(f64, f64)>,
    /// One unit is as long on both axes (a path in the x–y plane).
    pub equal_axes: bool,
    /// Sentences under the legend (e.g. what the panel leaves out).
    pub remarks: Vec<String>,
}

impl Panel {
    fn new(title: impl Into<String>, x: Axis, y: Axis) -> Panel {
        Panel {
            title: title.into(),
            x,
            y,
            lines: Vec::new(),
            notes: Vec::new(),
            x_range: None,
            remarks: Vec::new(),
            equal_axes: false,
        }
    }

    /// A labelled line with markers and its interval as a shaded band.
    fn band(&mut self, label: impl Into<String>, color: usize, series: [Vec<(f64, f64)>; 3]) {
        self.band_above(label, color, series, f64::NEG_INFINITY);
    }

    /// The last line drawn dashed, under `label` (a line that rests on little data).
    fn dash_last(&mut self, label: String) {
        if let Some(l) = self.lines.last_mut() {
            l.style = Style::Dashed;
            l.label = Some(label);
        }
    }

    /// [`Panel::band`] of a quantity that cannot be negative (a delay): the
    /// interval's lower end is clamped at 0.
    fn band_nonnegative(&mut self, label: impl Into<String>, color: usize, series: [Vec<(f64, f64)>; 3]) {
        self.band_above(label, color, series, 0.0);
    }

    fn band_above(&mut self, label: impl Into<String>, color: usize, [mean, lo, hi]: [Vec<(f64, f64)>; 3], floor: f64) {
        let mut pairs: Vec<(f64, f64, f64)> = lo
            .iter()
            .filter_map(|&(x, l)| {
                let h = hi.iter().find(|p| p.0 == x)?.1;
                let l = l.max(floor);
                Some((x, l, h.max(l)))
            })
            .filter(|p| p.1.is_finite() && p.2.is_finite() && (!self.y.log || p.1 > 0.0))
            .collect();
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        match pairs.len() {
            0 => {}
            // One point: a bar.
            1 => self.lines.push(Line::unlabelled(
                vec![(pairs[0].0, pairs[0].1), (pairs[0].0, pairs[0].2)],
                color,
                Style::Solid,
            )),
            _ => {
                let outline = pairs.iter().map(|p| (p.0, p.1)).chain(pairs.iter().rev().map(|p| (p.0, p.2))).collect();
                self.lines.push(Line::unlabelled(outline, color, Style::Band));
            }
        }
        self.lines.push(Line::new(label, mean, color, Style::LineMarkers));
    }
}

#[derive(Clone, Debug)]
pub struct Figure {
    /// File stem.
    pub name: String,
    /// What the figure shows (the report's caption).
    pub title: String,
    pub panels: Vec<Panel>,
    pub columns: usize,
}

const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// The palette index of legend-only keys and reference lines (grey).
const NEUTRAL: usize = 7;

/// The opacity of a shaded interval.
const BAND_ALPHA: f64 = 0.18;

/// The embedded font (DejaVu Sans, see assets/DejaVuSans-LICENSE.txt): the
/// PNGs need glyphs, and no system font lookup is wanted.
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let font: &'static [u8] = include_bytes!("../../assets/DejaVuSans.ttf");
        if plotters::style::register_font("sans-serif", FontStyle::Normal, font).is_err() {
            panic!("the embedded font does not parse");
        }
    });
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing a figure: {e:?}")
}

fn tick(v: f64, log: bool) -> String {
    if log {
        let x = 10f64.powf(v.round());
        if (0.01..100_000.0).contains(&x) { format!("{}", (x * 1e4).round() / 1e4) } else { format!("{x:.0e}") }
    } else {
        let a = v.abs();
        if a < 1e-15 {
            "0".to_string()
        } else if !(1e-3..1e5).contains(&a) {
            format!("{v:.1e}")
        } else {
            format!("{}", (v * 1e6).round() / 1e6)
        }
    }
}

fn axis_value(v: f64, log: bool) -> Option<f64> {
    let t = if log { (v > 0.0).then(|| v.log10())? } else { v };
    t.is_finite().then_some(t)
}

fn range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let pad = if hi > lo { 0.06 * (hi - lo) } else { 0.5 * lo.abs().max(1e-9) };
    (lo - pad)..(hi + pad)
}

/// The plotted range of an axis and how many labels it gets. A log axis
/// (values in decades) is labelled at each whole decade: it spans the data
/// with a small margin where that holds two or more decades, else the whole
/// decades around the data.
fn axis_range(values: impl Iterator<Item = f64>, log: bool) -> (std::ops::Range<f64>, usize) {
    if !log {
        return (range(values), 8);
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0..1.0, 2);
    }
    let pad = 0.04 * (hi - lo).max(1.0);
    let (a, b) = (lo - pad, hi + pad);
    let (a, b) = if b.floor() - a.ceil() >= 1.0 { (a, b) } else { (a.floor(), b.ceil().max(a.floor() + 1.0)) };
    (a..b, (b.floor() - a.ceil()) as usize + 1)
}

/// Pixel sizes of a panel's plotting area (its legend column comes beside it).
const PANEL_W: u32 = 560;
const PANEL_H: u32 = 400;
/// The legend column: the key's icon, the gap after it, the widest text.
const KEY_ICON: i32 = 30;
const KEY_GAP: i32 = 8;
const KEY_TEXT_MAX: u32 = 200;
const KEY_REMARK_MIN: u32 = 150;
const KEY_FONT: f64 = 13.0;
const KEY_LINE: i32 = 16;
const TITLE_FONT: f64 = 20.0;
const TITLE_LINE: u32 = 26;

/// The width of `text` in the embedded font, in pixels.
fn text_width(text: &str, size: f64) -> u32 {
    ("sans-serif", size)
        .into_font()
        .box_size(text)
        .map(|(w, _)| w)
        .unwrap_or_else(|_| (text.chars().count() as f64 * size * 0.6) as u32)
}

/// `text` in lines no wider than `max` pixels, broken at spaces.
fn wrap(text: &str, size: f64, max: u32) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in text.split(' ') {
        let candidate = if line.is_empty() { word.to_string() } else { format!("{line} {word}") };
        if !line.is_empty() && text_width(&candidate, size) > max {
            lines.push(std::mem::replace(&mut line, word.to_string()));
        } else {
            line = candidate;
        }
    }
    lines.push(line);
    lines
}

/// The figure's pixel layout: the legend column's text width (0: no
/// legend), the title's lines and the whole size.
struct Layout {
    key_text: u32,
    title: Vec<String>,
    size: (u32, u32),
}

impl Layout {
    fn of(fig: &Figure) -> Layout {
        let labels = fig.panels.iter().flat_map(|p| p.lines.iter().filter_map(|l| l.label.as_deref()));
        let mut key_text = labels.map(|t| text_width(t, KEY_FONT).min(KEY_TEXT_MAX)).max().unwrap_or(0);
        // Remarks wrap to the column, which they widen to a readable measure.
        if fig.panels.iter().any(|p| !p.remarks.is_empty()) {
            key_text = key_text.max(KEY_REMARK_MIN);
        }
        let columns = fig.columns.max(1) as u32;
        let rows = fig.panels.len().div_ceil(fig.columns.max(1)) as u32;
        let width = columns * (PANEL_W + Layout::key_width(key_text));
        let title = wrap(&fig.title, TITLE_FONT, width.saturating_sub(40));
        let size = (width, rows * PANEL_H + Layout::title_height(title.len()));
        Layout { key_text, title, size }
    }
    fn key_width(key_text: u32) -> u32 {
        if key_text == 0 { 0 } else { (4 + KEY_ICON + KEY_GAP) as u32 + key_text + 14 }
    }
    fn title_height(lines: usize) -> u32 {
        12 + TITLE_LINE * lines as u32
    }
}

/// A hollow ▽ centred on the origin, in pixel offsets.
const HOLLOW: [(i32, i32); 4] = [(-6, -4), (6, -4), (0, 6), (-6, -4)];

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &Figure) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let layout = Layout::of(fig);
    root.fill(&WHITE).map_err(plot_err)?;
    let (head, body) = root.split_vertically(Layout::title_height(layout.title.len()));
    let title_style = TextStyle::from(("sans-serif", TITLE_FONT).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
    for (i, line) in layout.title.iter().enumerate() {
        head.draw_text(line, &title_style, ((layout.size.0 / 2) as i32, 8 + (TITLE_LINE as usize * i) as i32))
            .map_err(plot_err)?;
    }
    let columns = fig.columns.max(1);
    let rows = fig.panels.len().div_ceil(columns);
    let areas = body.split_evenly((rows, columns));
    for (panel, area) in fig.panels.iter().zip(areas) {
        let (plot, key) = area.split_horizontally(PANEL_W);
        draw_panel(&plot, panel)?;
        if layout.key_text > 0 {
            draw_key(&key, panel, layout.key_text)?;
        }
    }
    root.present().map_err(plot_err)?;
    Ok(())
}

/// One panel's axes, lines and notes.
fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let (xl, yl) = (panel.x.log, panel.y.log);
    let x_limits = panel.x_range.map(|(a, b)| (axis_value(a, xl), axis_value(b, xl)));
    let inside = |x: f64| match x_limits {
        Some((Some(a), Some(b))) => x >= a - 1e-9 && x <= b + 1e-9,
        _ => true,
    };
    let pts = |l: &Line| -> Vec<(f64, f64)> {
        l.points
            .iter()
            .filter_map(|&(x, y)| Some((axis_value(x, xl)?, axis_value(y, yl)?)))
            .filter(|p| inside(p.0))
            .collect()
    };
    let all: Vec<(f64, f64)> = panel.lines.iter().flat_map(pts).collect();
    let (xr, nx) = match x_limits {
        Some((Some(a), Some(b))) => axis_range([a, b].into_iter(), xl),
        _ => axis_range(all.iter().map(|p| p.0), xl),
    };
    let (mut yr, ny) = axis_range(all.iter().map(|p| p.1), yl);
    let mut xr = xr;
    if panel.equal_axes && !xl && !yl {
        // Metres per pixel alike on both axes: the wider span sets the scale.
        let per_px = ((xr.end - xr.start) / PANEL_W as f64).max((yr.end - yr.start) / PANEL_H as f64);
        let widen = |r: std::ops::Range<f64>, px: u32| {
            let (mid, half) = (0.5 * (r.start + r.end), 0.5 * per_px * px as f64);
            mid - half..mid + half
        };
        xr = widen(xr, PANEL_W);
        yr = widen(yr, PANEL_H);
    }
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(42)
        .y_label_area_size(78)
        .build_cartesian_2d(xr, yr)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(panel.x.label.as_str())
        .y_desc(panel.y.label.as_str())
        .x_labels(nx)
        .y_labels(ny)
        .x_label_formatter(&|v| tick(*v, xl))
        .y_label_formatter(&|v| tick(*v, yl))
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(plot_err)?;
    // Bands first, so that lines and markers lie on them.
    let mut order: Vec<&Line> = panel.lines.iter().filter(|l| l.style == Style::Band).collect();
    order.extend(panel.lines.iter().filter(|l| l.style != Style::Band));
    for line in order {
        let p = pts(line);
        if p.is_empty() {
            continue;
        }
        let c = PALETTE[line.color % PALETTE.len()];
        // Thick lines get long miter spikes at the sharp turns of a dense
        // time series: keep those one pixel wide.
        let w = if p.len() > 200 { 1 } else { 2 };
        match line.style {
            Style::Solid => chart.draw_series(LineSeries::new(p, c.stroke_width(w))),
            Style::Dashed => chart.draw_series(DashedLineSeries::new(p, 7, 5, c.stroke_width(w))),
            Style::LineMarkers => {
                chart.draw_series(LineSeries::new(p.clone(), c.stroke_width(2))).map_err(plot_err)?;
                chart.draw_series(p.into_iter().map(|q| Circle::new(q, 4, c.filled())))
            }
            Style::Markers => chart.draw_series(p.into_iter().map(|q| Circle::new(q, 4, c.filled()))),
            Style::Hollow => chart.draw_series(
                p.into_iter().map(|q| EmptyElement::at(q) + PathElement::new(HOLLOW.to_vec(), c.stroke_width(2))),
            ),
            Style::Band => chart.draw_series(std::iter::once(Polygon::new(p, c.mix(BAND_ALPHA).filled()))),
        }
        .map_err(plot_err)?;
    }
    let (x_start, x_end) = (chart.x_range().start, chart.x_range().end);
    let note_style = TextStyle::from(("sans-serif", 12).into_font());
    for (x, y, text) in &panel.notes {
        if let (Some(x), Some(y)) = (axis_value(*x, xl), axis_value(*y, yl))
            && inside(x)
        {
            // Near the right edge a note ends at its point, inside the plotting area.
            let text = if x > x_start + 0.8 * (x_end - x_start) {
                Text::new(format!("{} ", text.trim_start()), (x, y), note_style.pos(Pos::new(HPos::Right, VPos::Top)))
            } else {
                Text::new(text.clone(), (x, y), note_style.clone())
            };
            chart.draw_series(std::iter::once(text)).map_err(plot_err)?;
        }
    }
    Ok(())
}

/// The legend column of a panel: each labelled line's key, drawn as the
/// line is, then the panel's remarks.
fn draw_key<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel, text_w: u32) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let text_style = TextStyle::from(("sans-serif", KEY_FONT).into_font()).pos(Pos::new(HPos::Left, VPos::Top));
    let remark_style = text_style.color(&RGBColor(70, 70, 70));
    let x0 = 4;
    let tx = x0 + KEY_ICON + KEY_GAP;
    let mut y = 44;
    for line in panel.lines.iter().filter(|l| l.label.is_some()) {
        let label = line.label.as_deref().unwrap_or_default();
        let c = PALETTE[line.color % PALETTE.len()];
        let (cx, cy) = (x0 + KEY_ICON / 2, y + KEY_LINE / 2);
        let segment = |a: i32, b: i32| PathElement::new(vec![(x0 + a, cy), (x0 + b, cy)], c.stroke_width(2));
        let banded = panel.lines.iter().any(|l| l.style == Style::Band && l.color == line.color);
        if line.style == Style::Band || (banded && line.style == Style::LineMarkers) {
            area.draw(&Rectangle::new([(x0, cy - 7), (x0 + KEY_ICON, cy + 7)], c.mix(BAND_ALPHA).filled()))
                .map_err(plot_err)?;
        }
        match line.style {
            Style::Solid => area.draw(&segment(0, KEY_ICON)),
            Style::Dashed => {
                area.draw(&segment(0, 7)).map_err(plot_err)?;
                area.draw(&segment(12, 19)).map_err(plot_err)?;
                area.draw(&segment(24, KEY_ICON))
            }
            Style::LineMarkers => {
                area.draw(&segment(0, KEY_ICON)).map_err(plot_err)?;
                area.draw(&Circle::new((cx, cy), 4, c.filled()))
            }
            Style::Markers => area.draw(&Circle::new((cx, cy), 4, c.filled())),
            Style::Hollow => area.draw(&PathElement::new(
                HOLLOW.iter().map(|&(dx, dy)| (cx + dx, cy + dy)).collect::<Vec<_>>(),
                c.stroke_width(2),
            )),
            Style::Band => Ok(()),
        }
        .map_err(plot_err)?;
        let lines = wrap(label, KEY_FONT, text_w);
        for (i, l) in lines.iter().enumerate() {
            area.draw_text(l, &text_style, (tx, y + i as i32 * KEY_LINE)).map_err(plot_err)?;
        }
        y += KEY_LINE * lines.len() as i32 + 5;
    }
    y += 6;
    for remark in &panel.remarks {
        let lines = wrap(remark, KEY_FONT, text_w + (KEY_ICON + KEY_GAP) as u32);
        for (i, l) in lines.iter().enumerate() {
            area.draw_text(l, &remark_style, (x0, y + i as i32 * KEY_LINE)).map_err(plot_err)?;
        }
        y += KEY_LINE * lines.len() as i32 + 6;
    }
    Ok(())
}

/// Pixel size of a figure: 560 × 400 per panel, its legend column beside
/// each, and the title's lines above.
fn size(fig: &Figure) -> (u32, u32) {
    Layout::of(fig).size
}

/// The figure as an SVG document.
pub fn svg(fig: &Figure) -> anyhow::Result<String> {
    register_font();
    let mut out = String::new();
    draw(SVGBackend::with_string(&mut out, size(fig)).into_drawing_area(), fig)?;
    Ok(out)
}

/// Writes `dir/NAME.svg` and `dir/NAME.png` (`dir` a folder of the tool's
/// own: a symbolic link there is refused).
pub fn save(fig: &Figure, dir: &Path) -> anyhow::Result<[PathBuf; 2]> {
    register_font();
    crate::io::create_own_dir(dir)?;
    let svg_path = dir.join(format!("{}.svg", fig.name));
    crate::io::write_atomic(&svg_path, svg(fig)?.as_bytes())?;
    let png_path = dir.join(format!("{}.png", fig.name));
    crate::io::write_atomic(&png_path, &png(fig)?)?;
    Ok([svg_path, png_path])
}

/// The figure as PNG bytes, drawn and encoded in memory, so that the file is
/// written as every other one is: under a temporary name opened without
/// following links, then renamed (never a half-written PNG).
fn png(fig: &Figure) -> anyhow::Result<Vec<u8>> {
    let (w, h) = size(fig);
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    draw(BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area(), fig)?;
    let image = image::RgbImage::from_raw(w, h, rgb).context("the figure's pixels")?;
    let mut bytes = std::io::Cursor::new(Vec::new());
    image.write_to(&mut bytes, image::ImageOutputFormat::Png)?;
    Ok(bytes.into_inner())
}

/// The files the figures are drawn from: checked against the folder's
/// ledger before any is read ([`Inputs`]).
pub const INPUTS: [&str; 5] = ["summary.parquet", "runs.parquet", "traces.parquet", DETECTION, "run.json"];

/// Every figure the folder's data supports, its inputs checked first.
pub fn figures(dir: &Path) -> anyhow::Result<Vec<Figure>> {
    Inputs::check(dir, &INPUTS, Check::Verify)?;
    ledger::guarded(dir, || figures_of(dir, &CellTable::read(dir)?))
}

/// The figures of `dir`, with its per-cell table already read (its inputs
/// checked by the caller).
pub(crate) fn figures_of(dir: &Path, cells: &CellTable) -> anyhow::Result<Vec<Figure>> {
    let (study, ts) = run_record(dir);
    let mut out = Vec::new();
    let traces = dir.join("traces.parquet");
    if traces.exists() {
        out.extend(trace_figures(&study, &crate::results::table::read_parquet(&traces)?)?);
    }
    let detection = dir.join(DETECTION);
    if detection.exists() {
        out.extend(evaluation_figures(&study, &crate::results::table::read_parquet(&detection)?, ts)?);
    }
    out.extend(detector_figures(&study, cells, dir, ts)?);
    out.extend(gain_figures(&study, cells, dir)?);
    Ok(out)
}

/// What a study needs for `plot` to draw anything, for when it draws nothing.
pub const WHAT_FIGURES_NEED: &str = "figures need traced runs ([study] trace = N), a one-pass evaluation ([evaluate]), fault-free and faulty cells of the threshold rule at two or more h or λ (a [sweep] of detector.h or detector.lambda), a swept controller.k2 or controller.phi, or cases that differ in controller.switching; this folder's study has none of these (power.csv, where written, still holds detection per fault type and magnitude)";

/// Writes every figure to `dir/figures/` and, for a study with faults,
/// the power table `dir/power.csv`, its inputs checked first; returns the
/// files written.
pub fn plot_dir(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    plot_dir_with(dir, Check::Verify)
}

/// [`plot_dir`], its inputs checked or not; what it writes is recorded in
/// the folder's ledger.
pub fn plot_dir_with(dir: &Path, check: Check) -> anyhow::Result<Vec<PathBuf>> {
    let mut inputs = Inputs::open(dir, &INPUTS, check)?;
    let files = ledger::guarded(dir, || write_figures(dir))?;
    inputs.record(&files, "plot")?;
    Ok(files)
}

fn write_figures(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let cells = CellTable::read(dir)?;
    let figs = figures_of(dir, &cells)?;
    let mut files = Vec::new();
    if let Some(mut table) = crate::results::power::power_table(dir)? {
        let path = dir.join("power.csv");
        crate::results::table::write_csv(&mut table, &path)?;
        files.push(path);
    }
    for f in &figs {
        files.extend(save(f, &dir.join("figures"))?);
    }
    Ok(files)
}

/// A figure file's name part for a label ("noise.sigma=1e-6, residual.generator=parallel"
/// → "noise.sigma=1e-6__parallel"): a number keeps its field, a word stands
/// alone, anything a file name should not hold becomes `_`.
pub fn slug(label: &str) -> String {
    // A word without `=` belongs to the one before it ("Case 3", a list's items).
    let mut words: Vec<String> = Vec::new();
    for w in label.split([',', ' ']).filter(|t| !t.is_empty()) {
        match words.last_mut() {
            Some(last) if !w.contains('=') => *last = format!("{last}_{w}"),
            _ => words.push(w.to_string()),
        }
    }
    let tokens = words.iter().map(|t| match t.split_once('=') {
        Some((k, v)) if v.parse::<f64>().is_ok() => format!("{k}={v}"),
        Some((_, v)) => v.to_string(),
        None => t.clone(),
    });
    let clean = |t: String| -> String {
        let mapped: String =
            t.chars().map(|c| if c.is_ascii_alphanumeric() || "._=-".contains(c) { c } else { '_' }).collect();
        mapped.split('_').filter(|p| !p.is_empty()).collect::<Vec<_>>().join("_")
    };
    let joined = tokens.map(clean).filter(|t| !t.is_empty()).collect::<Vec<_>>().join("__");
    joined.chars().take(120).collect()
}

#[cfg(test)]
#[test]
fn figure_names_say_what_they_show() {
    assert_eq!(slug("noise.sigma=1e-6, residual.generator=series_parallel"), "noise.sigma=1e-6__series_parallel");
    assert_eq!(slug("Case 3"), "Case_3");
    assert_eq!(slug("bias noise.sigma=1e-5 controller.law=sat"), "bias__noise.sigma=1e-5__sat");
    assert!(slug(&"x=y ".repeat(100)).len() <= 120);
}

/// `base__slug(label)`, with the group's number where two labels give one name.
fn named(base: &str, label: &str, n: usize, taken: &mut Vec<String>) -> String {
    let mut name = if label.is_empty() { base.to_string() } else { format!("{base}__{}", slug(label)) };
    if taken.contains(&name) {
        name = format!("{name}_{n}");
    }
    taken.push(name.clone());
    name
}

/// Below this many detections a mean delay's line is dashed.
pub const THIN_DETECTIONS: f64 = 5.0;

/// Traced instances drawn, at most (the rest stay in traces.parquet).
pub const MAX_TRACE_FIGURES: usize = 12;

fn trace_figures(study: &str, df: &DataFrame) -> anyhow::Result<Vec<Figure>> {
    let index = f64s(df, "index")?;
    let labels = strs(df, "cell_label")?;
    let col = |n: &str| f64s(df, n);
    let t = col("t")?;
    let alarm = bools(df, "alarm")?;
    let switched = bools(df, "switched")?;
    // A folder written before traces kept the onset has none to mark.
    let onset = f64s(df, "fault_onset").unwrap_or_else(|_| vec![None; df.height()]);
    let mut order: Vec<u32> = Vec::new();
    for i in index.iter().flatten() {
        if !order.contains(&(*i as u32)) {
            order.push(*i as u32);
        }
    }
    let mut figs = Vec::new();
    for &inst in order.iter().take(MAX_TRACE_FIGURES) {
        let rows: Vec<usize> = (0..index.len()).filter(|&r| index[r] == Some(inst as f64)).collect();
        let label = &labels[rows[0]];
        let series = |y: &[Option<f64>], x: &[Option<f64>]| -> Vec<(f64, f64)> {
            rows.iter().filter_map(|&r| Some((x[r]?, y[r]?))).collect()
        };
        let alarm_t = rows.iter().find(|&&r| alarm[r]).and_then(|&r| t[r]);
        let title = |what: &str| format!("{study} · {label} · instance {inst}: {what}");
        // Named by what it shows: the cell and the instance.
        let stem = format!("trace__{}__i{inst}", slug(label));
        // The fault's onset, the first alarm and the switch to K2, each a
        // vertical line across the data it is drawn over.
        let onset_t = rows.iter().find_map(|&r| onset[r]);
        let switch_t = rows.iter().find(|&&r| switched[r]).and_then(|&r| t[r]);
        let events: Vec<(String, f64, usize)> = [
            onset_t.map(|x| (format!("fault onset, t = {x:.2} s"), x, 4)),
            alarm_t.map(|x| (format!("first alarm, t = {x:.2} s"), x, NEUTRAL)),
            switch_t.map(|x| (format!("switch to K2, t = {x:.2} s"), x, 3)),
        ]
        .into_iter()
        .flatten()
        .collect();
        let with_events = |p: &mut Panel, ys: &[&[Option<f64>]]| {
            let v: Vec<f64> = ys.iter().flat_map(|y| rows.iter().filter_map(|&r| y[r])).collect();
            let (lo, hi) = v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
            if lo.is_finite() {
                for (name, x, color) in &events {
                    p.lines.push(Line::new(name.clone(), vec![(*x, lo), (*x, hi)], *color, Style::Dashed));
                }
            }
        };

        // Task space, seen from above: desired, true, the MLP's prediction.
        let (xr, yr, xt, yt, xp, yp) =
            (col("x_ref")?, col("y_ref")?, col("x")?, col("y")?, col("x_pred")?, col("y_pred")?);
        // Desired and true paths at one scale on both axes; the errors, which
        // the paths hide at this scale, in the panel beside it.
        let mut p = Panel::new("path in the x–y plane (equal axes)", lin("x (m)"), lin("y (m)"));
        p.equal_axes = true;
        p.lines.push(Line::new("desired", series(&yr, &xr), 0, Style::Solid));
        p.lines.push(Line::new("true", series(&yt, &xt), 1, Style::Dashed));
        let mut q = Panel::new(
            "task-space error: distance of the true tool position from the desired",
            lin("t (s)"),
            lin("error (mm)"),
        );
        let (zr, zt) = (col("z_ref")?, col("z")?);
        let err: Vec<Option<f64>> = (0..t.len())
            .map(|r| {
                Some(1e3 * ((xr[r]? - xt[r]?).powi(2) + (yr[r]? - yt[r]?).powi(2) + (zr[r]? - zt[r]?).powi(2)).sqrt())
            })
            .collect();
        q.lines.push(Line::new("true error", series(&err, &t), 1, Style::Solid));
        // The MLP's one-step prediction against the true position.
        let zp = col("z_pred")?;
        let miss: Vec<Option<f64>> = (0..t.len())
            .map(|r| {
                Some(1e3 * ((xp[r]? - xt[r]?).powi(2) + (yp[r]? - yt[r]?).powi(2) + (zp[r]? - zt[r]?).powi(2)).sqrt())
            })
            .collect();
        q.lines.push(Line::new("MLP prediction − true", series(&miss, &t), 2, Style::Dashed));
        with_events(&mut q, &[&err, &miss]);
        figs.push(Figure {
            name: format!("{stem}_task"),
            title: title("path in the x–y plane and task-space tracking error"),
            panels: vec![p, q],
            columns: 2,
        });

        // x, y, z against time.
        let mut panels = Vec::new();
        for axis in ["x", "y", "z"] {
            let (d, tr, pr) = (col(&format!("{axis}_ref"))?, col(axis)?, col(&format!("{axis}_pred"))?);
            let mut p = Panel::new(format!("{axis} against time"), lin("t (s)"), lin(&format!("{axis} (m)")));
            p.lines.push(Line::new("desired", series(&d, &t), 0, Style::Solid));
            p.lines.push(Line::new("true", series(&tr, &t), 1, Style::Dashed));
            p.lines.push(Line::new("MLP prediction", series(&pr, &t), 2, Style::Dashed));
            panels.push(p);
        }
        figs.push(Figure {
            name: format!("{stem}_xyz"),
            title: title("x, y and z against time: desired, true and the MLP's prediction"),
            panels,
            columns: 3,
        });

        // Torques.
        let mut panels = Vec::new();
        for (j, unit) in [("q1", "N·m"), ("q2", "N·m"), ("q3", "N")] {
            let tau = col(&format!("tau_{j}"))?;
            let mut p =
                Panel::new(format!("joint {} command", &j[1..]), lin("t (s)"), lin(&format!("τ{} ({unit})", &j[1..])));
            p.lines.push(Line::new("τ commanded", series(&tau, &t), 0, Style::Solid));
            with_events(&mut p, &[&tau]);
            panels.push(p);
        }
        figs.push(Figure {
            name: format!("{stem}_torque"),
            title: title("commanded joint torques (forces) against time"),
            panels,
            columns: 3,
        });

        // Residuals with the threshold ±λ σ̂_r.
        let mut panels = Vec::new();
        for (c, unit) in [("q1", "rad"), ("q2", "rad"), ("q3", "m"), ("qd1", "rad/s"), ("qd2", "rad/s"), ("qd3", "m/s")]
        {
            let r = col(&format!("residual_{c}"))?;
            let th = col(&format!("threshold_{c}"))?;
            let neg: Vec<Option<f64>> = th.iter().map(|v| v.map(|x| -x)).collect();
            let mut p = Panel::new(format!("residual {c}"), lin("t (s)"), lin(&format!("r ({unit})")));
            p.lines.push(Line::new("residual", series(&r, &t), 0, Style::Solid));
            p.lines.push(Line::new("threshold ±λ · estimated σ", series(&th, &t), 1, Style::Dashed));
            p.lines.push(Line::unlabelled(series(&neg, &t), 1, Style::Dashed));
            with_events(&mut p, &[&r, &th, &neg]);
            panels.push(p);
        }
        figs.push(Figure {
            name: format!("{stem}_residual"),
            title: title("residuals of the six channels and the threshold ±λ · estimated σ"),
            panels,
            columns: 3,
        });
    }
    Ok(figs)
}

/// False alarms per hour of the threshold rule on i.i.d. standard normal
/// residuals in 6 independent channels: each exceeds λ with
/// p = 2 (1 − Φ(λ)), and the first run of h in any of 6 channels comes after
/// about ARL(p, h)/6 steps (docs/MODEL.md §7).
pub fn iid_false_alarms_per_hour(lambda: Real, h: u32, ts: Real) -> Real {
    let p = 2.0 * normal_sf(lambda);
    6.0 * 3600.0 / (expected_run_length(p, h) * ts)
}

/// The folder's study name and control period from its run.json: the
/// folder's path and the default period where it has none (or, for the
/// period, was written before run.json recorded it).
fn run_record(dir: &Path) -> (String, Real) {
    let meta = std::fs::read_to_string(dir.join("run.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .unwrap_or_default();
    let study = meta["study"].as_str().map_or_else(|| dir.display().to_string(), String::from);
    (study, meta["control_period"].as_f64().unwrap_or(CONTROL_PERIOD))
}

/// The upper end of the 95 % exact (Garwood) interval of a rate with no
/// events in `hours`, where such a cell is drawn (3.689 / hours).
fn zero_event_bound(hours: f64) -> f64 {
    crate::results::stats::garwood(0.0, hours, 0.95).1
}

/// One point of an operating characteristic: (false alarms per hour, drawn
/// at its bound, λ, mean delay, detection probability).
type OcPoint = (f64, bool, f64, Option<f64>, f64);

/// The detector figures, one set per combination of the swept fields other
/// than h, λ and the fault's (e.g. one per residual generator).
fn detector_figures(study: &str, cells: &CellTable, dir: &Path, ts: Real) -> anyhow::Result<Vec<Figure>> {
    let others: Vec<String> = cells
        .names()
        .into_iter()
        .filter(|n| {
            n.contains('.') && !["detector.h", "detector.lambda"].contains(&n.as_str()) && !n.starts_with("fault.")
        })
        .collect();
    let cols: Vec<Vec<String>> = others.iter().map(|n| cells.strs(n)).collect::<anyhow::Result<_>>()?;
    let key = |c: usize| others.iter().zip(&cols).map(|(n, v)| format!("{n}={}", v[c])).collect::<Vec<_>>().join(", ");
    let mut groups: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for c in 0..cells.len() {
        groups.entry(key(c)).or_default().push(c);
    }
    let mut runs: Option<RunColumns> = None;
    let mut figs = Vec::new();
    let single = groups.len() == 1;
    let mut taken = Vec::new();
    for (n, (label, members)) in groups.into_iter().enumerate() {
        let (title, suffix) = if single {
            (study.to_string(), String::new())
        } else {
            let suffix = named("", &label, n, &mut taken);
            (format!("{study} · {label}"), suffix)
        };
        figs.append(&mut detector_group(&title, &suffix, cells, &members, dir, ts, &mut runs)?);
    }
    Ok(figs)
}

/// The operating characteristic (from the summary's per-cell counts) and
/// power curves (per run), when the cells `members` vary h or λ and hold
/// fault-free and faulty runs. `runs` is read on first need.
fn detector_group(
    study: &str,
    suffix: &str,
    cells: &CellTable,
    members: &[usize],
    dir: &Path,
    ts: Real,
    runs: &mut Option<RunColumns>,
) -> anyhow::Result<Vec<Figure>> {
    let (h, lambda, rule, kind) =
        (cells.nums("h")?, cells.nums("lambda")?, cells.strs("rule")?, cells.strs("fault_type")?);
    let threshold: Vec<usize> = members.iter().copied().filter(|&c| rule[c] == "threshold").collect();
    let all_h = sorted_distinct(threshold.iter().map(|&c| h[c]));
    let hs = shown_h(&all_h);
    let lambdas = sorted_distinct(threshold.iter().map(|&c| lambda[c]));
    let has_free = threshold.iter().any(|&c| kind[c] == "none");
    let has_faulty = threshold.iter().any(|&c| kind[c] != "none");
    if (all_h.len() < 2 && lambdas.len() < 2) || !has_free || !has_faulty {
        return Ok(Vec::new());
    }
    let count = |name: &str| -> anyhow::Result<Vec<f64>> {
        Ok(cells.nums(name)?.into_iter().map(|v| if v.is_nan() { 0.0 } else { v }).collect())
    };
    let (n_fa, hours, n_det, n_faulty) =
        (count("n_false_alarm")?, count("fault_free_exposure_hours")?, count("n_detected")?, count("n_faulty")?);
    let delay_mean = cells.nums("delay_mean")?;

    // Per (h, λ): false alarms per hour (fault-free cells) and mean delay (faulty cells).
    let mut oc = Panel::new(
        "mean delay (detected runs) against false alarms",
        log("false alarms per hour (fault-free runs)"),
        lin("mean detection delay (s)"),
    );
    let mut roc = Panel::new(
        "detection probability against false alarms",
        log("false alarms per hour (fault-free runs)"),
        lin("detection probability"),
    );
    let mut rate = Panel::new("false alarms per hour against λ", lin(LAMBDA_AXIS), log("false alarms per hour"));
    let (h_first, h_last) = (hs[0], hs[hs.len() - 1]);
    for (c, &hv) in hs.iter().enumerate() {
        // (x = false alarms per hour, is an upper bound, λ, mean delay, detection probability)
        let mut pts: Vec<OcPoint> = Vec::new();
        for &lv in &lambdas {
            let here: Vec<usize> = threshold.iter().copied().filter(|&x| h[x] == hv && lambda[x] == lv).collect();
            let (free, faulty): (Vec<usize>, Vec<usize>) = here.iter().partition(|&&x| kind[x] == "none");
            if free.is_empty() || faulty.is_empty() {
                continue;
            }
            let hrs: f64 = free.iter().map(|&x| hours[x]).sum();
            let fa: f64 = free.iter().map(|&x| n_fa[x]).sum();
            let det: f64 = faulty.iter().map(|&x| n_det[x]).sum();
            let total: f64 = faulty.iter().map(|&x| n_faulty[x]).sum();
            let delay_sum: f64 = faulty.iter().filter(|&&x| n_det[x] > 0.0).map(|&x| delay_mean[x] * n_det[x]).sum();
            let mean = (det > 0.0).then(|| delay_sum / det);
            let p_det = if total > 0.0 { det / total } else { f64::NAN };
            let (x, bound) = if fa > 0.0 { (fa / hrs, false) } else { (zero_event_bound(hrs), true) };
            pts.push((x, bound, lv, mean, p_det));
        }
        let pick = |bound: bool, y: &dyn Fn(&OcPoint) -> Option<f64>| -> Vec<(f64, f64)> {
            pts.iter().filter(|p| p.1 == bound).filter_map(|p| Some((p.0, y(p)?))).collect()
        };
        let by_x = |mut v: Vec<(f64, f64)>| {
            v.sort_by(|a, b| a.0.total_cmp(&b.0));
            v
        };
        for (panel, y) in
            [(&mut oc, &(|p: &OcPoint| p.3) as &dyn Fn(&OcPoint) -> Option<f64>), (&mut roc, &|p: &OcPoint| Some(p.4))]
        {
            let all: Vec<(f64, f64)> = pts.iter().filter_map(|p| Some((p.0, y(p)?))).collect();
            panel.lines.push(Line::new(format!("h = {hv}"), by_x(all), c, Style::Solid));
            panel.lines.push(Line::unlabelled(pick(false, y), c, Style::Markers));
            panel.lines.push(Line::unlabelled(pick(true, y), c, Style::Hollow));
            if hv == h_first || hv == h_last {
                for p in &pts {
                    if let Some(v) = y(p) {
                        panel.notes.push((p.0, v, format!(" λ={}", p.2)));
                    }
                }
            }
        }
        let fa_pts: Vec<(f64, f64)> = pts.iter().filter(|p| !p.1).map(|p| (p.2, p.0)).collect();
        let fa_bound: Vec<(f64, f64)> = pts.iter().filter(|p| p.1).map(|p| (p.2, p.0)).collect();
        rate.lines.push(Line::new(format!("h = {hv}"), fa_pts, c, Style::LineMarkers));
        rate.lines.push(Line::unlabelled(fa_bound, c, Style::Hollow));
        let (l0, l1) = (lambdas[0], lambdas[lambdas.len() - 1]);
        let analytic: Vec<(f64, f64)> = (0..=40)
            .map(|i| l0 + (l1 - l0) * i as f64 / 40.0)
            .map(|l| (l, iid_false_alarms_per_hour(l, hv as u32, ts)))
            .filter(|p| p.1 > 1e-3)
            .collect();
        rate.lines.push(Line::unlabelled(analytic, c, Style::Dashed));
    }
    for panel in [&mut oc, &mut roc] {
        panel.lines.push(Line::key("false alarms seen: the measured rate", Style::Markers));
        panel.lines.push(Line::key(HOLLOW_KEY, Style::Hollow));
        panel.remarks.push("one point per evaluated λ, labelled at the first and last h".into());
    }
    rate.lines.push(Line::key("measured rate", Style::Markers));
    rate.lines.push(Line::key(HOLLOW_KEY, Style::Hollow));
    rate.lines.push(Line::key("i.i.d. N(0, 1) residuals, analytic", Style::Dashed));
    for p in [&mut oc, &mut roc, &mut rate] {
        p.remarks.extend(h_remark(&hs, &all_h));
    }
    let mut figs = vec![Figure {
        name: format!("operating_characteristic{suffix}"),
        title: format!(
            "{study}: the threshold detector at each evaluated (h, λ): mean delay and detection probability against the fault-free false-alarm rate, and that rate against λ with the i.i.d. baseline"
        ),
        panels: vec![oc, roc, rate],
        columns: 3,
    }];

    // Power curves: detection probability against magnitude, per fault type, at the middle λ.
    if runs.is_none() {
        *runs = Some(RunColumns::read(&dir.join("runs.parquet"), &["fault_magnitude", "detected"])?);
    }
    let runs = runs.as_ref().expect("read above");
    let (cell, magnitude, detected) = (&runs.cell, runs.get("fault_magnitude"), runs.get("detected"));
    let lmid = lambdas[lambdas.len() / 2];
    let mut panels = Vec::new();
    let mut kinds: Vec<String> = threshold.iter().map(|&c| kind[c].clone()).filter(|k| k != "none").collect();
    kinds.sort();
    kinds.dedup();
    let mut in_group = vec![false; cells.len()];
    for &c in &threshold {
        in_group[c] = lambda[c] == lmid;
    }
    for k in &kinds {
        let rows: Vec<usize> =
            (0..cell.len()).filter(|&r| in_group[cell[r] as usize] && kind[cell[r] as usize] == *k).collect();
        let mags: Vec<f64> = rows.iter().map(|&r| magnitude[r]).collect();
        let (centres, bin) = crate::results::stats::magnitude_bins(&mags);
        let mut p = Panel::new(
            format!("{k} faults, λ = {lmid} (bars: 95 % Clopper–Pearson)"),
            log(if k == "drift" { "drift rate (rad/s or m/s)" } else { "fault magnitude (rad or m)" }),
            lin("detection probability"),
        );
        for (c, &hv) in hs.iter().enumerate() {
            let mut pts = Vec::new();
            for (b, &m) in centres.iter().enumerate() {
                let (mut n, mut x) = (0.0, 0.0);
                for (r, bb) in rows.iter().zip(&bin) {
                    if *bb == b && h[cell[*r] as usize] == hv {
                        n += 1.0;
                        x += detected[*r];
                    }
                }
                if n == 0.0 {
                    continue;
                }
                let (lo, hi) = crate::results::stats::clopper_pearson(x, n, 0.95);
                pts.push((m, x / n));
                p.lines.push(Line::unlabelled(vec![(m, lo), (m, hi)], c, Style::Solid));
            }
            p.lines.push(Line::new(format!("h = {hv}"), pts, c, Style::LineMarkers));
        }
        p.remarks.extend(h_remark(&hs, &all_h));
        panels.push(p);
    }
    if !panels.is_empty() {
        let columns = panels.len().min(3);
        figs.push(Figure {
            name: format!("power{suffix}"),
            title: format!(
                "{study}: power curves, the detection probability against the fault's magnitude at λ = {lmid}, per fault type and h"
            ),
            panels,
            columns,
        });
    }
    Ok(figs)
}

/// The legend of a hollow marker.
const HOLLOW_KEY: &str = "no false alarm seen: drawn at the 95 % upper bound";

/// The false-alarm targets (per hour) the matched-rate figures sweep.
pub const TARGETS_PER_HOUR: [f64; 13] = [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0];

/// The confidence of the calibration the matched-rate figures draw.
const CALIBRATION_CONFIDENCE: f64 = 0.95;

/// What the matched-rate panels leave out: the targets no drawn h has a λ*
/// for, and why (λ* needs the one-sided upper bound of the fault-free rate
/// at or below the target): a fault-free exposure too short to show so low
/// a rate even without a false alarm, or an evaluated λ grid whose largest
/// value still alarms too often.
fn unsupported_targets(part: &DataFrame, hs: &[f64], supported: &[f64]) -> anyhow::Result<Vec<String>> {
    let missing: Vec<f64> = TARGETS_PER_HOUR.iter().copied().filter(|t| !supported.contains(t)).collect();
    if missing.is_empty() {
        return Ok(Vec::new());
    }
    let free = part.clone().lazy().filter(col("fault_type").eq(lit("none"))).collect()?;
    let (h, lambda, hours) = (f64s(&free, "h")?, f64s(&free, "lambda")?, f64s(&free, "fault_free_exposure_hours")?);
    // Per drawn h, the exposure of the fault-free setting at its largest λ.
    let exposure: Vec<f64> = hs
        .iter()
        .filter_map(|&hv| {
            (0..free.height())
                .filter(|&r| h[r] == Some(hv))
                .max_by(|&a, &b| lambda[a].unwrap_or(f64::NAN).total_cmp(&lambda[b].unwrap_or(f64::NAN)))
                .map(|r| hours[r].unwrap_or(0.0))
        })
        .collect();
    let quiet_bound = |hrs: f64| crate::results::stats::garwood(0.0, hrs, 2.0 * CALIBRATION_CONFIDENCE - 1.0).1;
    let (short, grid): (Vec<f64>, Vec<f64>) =
        missing.into_iter().partition(|&t| exposure.iter().all(|&hrs| !(quiet_bound(hrs) <= t)));
    let list = |v: &[f64]| v.iter().map(f64::to_string).collect::<Vec<_>>().join(", ");
    let mut out = Vec::new();
    if !short.is_empty() {
        let hrs = exposure.iter().copied().fold(0.0, f64::max);
        let hrs = if hrs >= 10.0 { format!("{hrs:.0}") } else { format!("{hrs:.2}") };
        out.push(format!(
            "not drawn: targets {} per hour, no λ*(h); {hrs} h of fault-free exposure cannot show a rate that low",
            list(&short)
        ));
    }
    if !grid.is_empty() {
        out.push(format!(
            "not drawn: targets {} per hour, beyond the evaluated λ grid (its largest λ alarms more often)",
            list(&grid)
        ));
    }
    Ok(out)
}

/// The one-pass evaluation's figures (detection.parquet), per group of
/// cells: detection at the calibrated λ*(h) against the false-alarm target
/// (the operating characteristic at matched false-alarm rate), and the
/// per-episode false-alarm probability against λ beside the exact i.i.d.
/// chain and the chain with the exceedance probability the h = 1 runs show.
fn evaluation_figures(study: &str, det: &DataFrame, ts: Real) -> anyhow::Result<Vec<Figure>> {
    use crate::results::calibrate::{Target, calibrate_table, group_fields};
    let fields = group_fields(det)?;
    let label_of = |df: &DataFrame, r: usize| -> anyhow::Result<String> {
        let mut parts = Vec::new();
        for f in &fields {
            parts.push(format!("{f}={}", strs(df, f)?[r]));
        }
        Ok(parts.join(", "))
    };
    let threshold = det.clone().lazy().filter(col("rule").eq(lit("threshold"))).collect()?;
    if threshold.height() == 0 {
        return Ok(Vec::new());
    }
    let mut labels: Vec<String> =
        (0..threshold.height()).map(|r| label_of(&threshold, r)).collect::<anyhow::Result<_>>()?;
    let all_labels = labels.clone();
    labels.sort();
    labels.dedup();
    // λ*(h) and detection at it, for every target.
    let mut calibrated = Vec::new();
    for &t in &TARGETS_PER_HOUR {
        calibrated.push((t, calibrate_table(&threshold, Target::PerHour(t), CALIBRATION_CONFIDENCE)?.0));
    }
    let mut figs = Vec::new();
    let mut taken = Vec::new();
    for (g, label) in labels.iter().enumerate() {
        let suffix = if labels.len() > 1 { named("", label, g, &mut taken) } else { String::new() };
        let title = if label.is_empty() { study.to_string() } else { format!("{study} · {label}") };
        let rows: Vec<u32> = (0..threshold.height() as u32).filter(|&r| &all_labels[r as usize] == label).collect();
        let part = threshold.take(&IdxCa::from_vec("rows".into(), rows))?;
        let row_label = |r: &crate::results::calibrate::CalibrationRow| {
            r.group.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(", ")
        };
        let kind = strs(&part, "fault_type")?;
        let case = strs(&part, "case")?;
        let mut faulty: Vec<String> =
            (0..part.height()).filter(|&r| kind[r] != "none").map(|r| case[r].clone()).collect();
        faulty.sort();
        faulty.dedup();
        let all_h = sorted_distinct(f64s(&part, "h")?.into_iter().flatten());
        let hs = shown_h(&all_h);
        // The targets some drawn h has a λ* for: the x range drawn.
        let here = |r: &crate::results::calibrate::CalibrationRow| {
            row_label(r) == *label && r.h.is_some_and(|h| hs.contains(&(h as f64)))
        };
        let supported: Vec<f64> = calibrated
            .iter()
            .filter(|(_, rows)| rows.iter().any(|r| here(r) && r.lambda_star.is_some()))
            .map(|(t, _)| *t)
            .collect();
        let x_range = supported.first().zip(supported.last()).map(|(a, b)| (*a, *b));
        // No target with a λ*: nothing to draw at λ*.
        let drawn: &[String] = if x_range.is_some() { &faulty } else { &[] };
        let mut remarks = unsupported_targets(&part, &hs, &supported)?;
        remarks.extend(h_remark(&hs, &all_h));
        let x_axis = || log("false-alarm target (per hour)");
        let mut panels = Vec::new();
        for fc in drawn {
            let mut p_det = Panel::new(
                format!("{fc}: detection probability at λ*(h) (shaded: 95 % CP)"),
                x_axis(),
                lin("detection probability"),
            );
            let mut p_delay = Panel::new(
                format!("{fc}: mean delay at λ*(h), detected runs (shaded: 95 % t)"),
                x_axis(),
                lin("mean detection delay (s)"),
            );
            let mut p_excess = Panel::new(
                format!("{fc}: excess P(alarm within D) at λ*(h) (shaded: 95 %)"),
                x_axis(),
                lin("in-time alarm probability − fault-free"),
            );
            for (c, &hv) in hs.iter().enumerate() {
                let mut pts: [Vec<(f64, f64)>; 11] = Default::default();
                let mut fewest = f64::INFINITY;
                for (t, rows) in &calibrated {
                    let Some(r) = rows.iter().find(|r| {
                        row_label(r) == *label && r.h == Some(hv as u32) && r.fault_case.as_deref() == Some(fc.as_str())
                    }) else {
                        continue;
                    };
                    for (k, v) in r.detection.iter().enumerate() {
                        if let Some(v) = v {
                            pts[k].push((*t, *v));
                        }
                    }
                    if r.detection[3].is_some() {
                        fewest = fewest.min(r.n_detected.unwrap_or(0.0));
                    }
                }
                let [d, dlo, dhi, m, mlo, mhi, _, _, e, elo, ehi] = pts;
                p_excess.band(format!("h = {hv}"), c, [e, elo, ehi]);
                p_det.band_nonnegative(format!("h = {hv}"), c, [d, dlo, dhi]);
                p_delay.band_nonnegative(format!("h = {hv}"), c, [m, mlo, mhi]);
                // A mean of fewer than 5 delays is drawn dashed, and says so.
                if fewest < THIN_DETECTIONS {
                    p_delay.dash_last(format!("h = {hv} (dashed: < {THIN_DETECTIONS} detections at a target)"));
                }
            }
            for p in [&mut p_det, &mut p_excess, &mut p_delay] {
                p.x_range = x_range;
                p.remarks.clone_from(&remarks);
            }
            panels.push(p_det);
            panels.push(p_excess);
            panels.push(p_delay);
        }
        if !panels.is_empty() {
            figs.push(Figure {
                name: format!("matched_false_alarms{suffix}"),
                title: format!(
                    "{title}: at the calibrated λ*(h), per false-alarm target: detection probability, excess in-time detection over the fault-free alarms, and mean delay"
                ),
                panels,
                columns: 3,
            });
        }
        // Per-episode false-alarm probability against λ, fault-free cell.
        let free = part.clone().lazy().filter(col("fault_type").eq(lit("none"))).collect()?;
        if free.height() == 0 {
            continue;
        }
        let (h, lambda, x, n, hours) = (
            f64s(&free, "h")?,
            f64s(&free, "lambda")?,
            f64s(&free, "n_false_alarm")?,
            f64s(&free, "n_runs")?,
            f64s(&free, "fault_free_exposure_hours")?,
        );
        // Armed steps per episode: the exposure of the quietest setting.
        let armed =
            (0..free.height()).filter_map(|r| Some(hours[r]? * 3600.0 / n[r]? / ts)).fold(0.0f64, f64::max).round()
                as u32;
        let mut panel = Panel::new(
            "fault-free runs, per evaluated (h, λ)",
            log(LAMBDA_AXIS),
            log("false-alarm probability per episode"),
        );
        let lambdas = sorted_distinct(lambda.iter().flatten().copied());
        // The exceedance probability per channel and step the h = 1 runs imply, per λ.
        let p_measured = |l: f64| -> Option<f64> {
            let r = (0..free.height()).find(|&r| h[r] == Some(1.0) && lambda[r] == Some(l))?;
            let fa = x[r]? / n[r]?;
            // 1 − P = (1 − p)^(6 · armed) for h = 1.
            (fa < 1.0).then(|| -((-fa).ln_1p() / (6.0 * armed as f64)).exp_m1())
        };
        for (c, &hv) in hs.iter().enumerate() {
            let mut seen = Vec::new();
            let mut bound = Vec::new();
            for r in (0..free.height()).filter(|&r| h[r] == Some(hv)) {
                let (Some(l), Some(xr), Some(nr)) = (lambda[r], x[r], n[r]) else { continue };
                if xr > 0.0 {
                    seen.push((l, xr / nr));
                } else {
                    bound.push((l, crate::results::stats::clopper_pearson(0.0, nr, 0.95).1));
                }
            }
            seen.sort_by(|a, b| a.0.total_cmp(&b.0));
            panel.lines.push(Line::new(format!("h = {hv}"), seen, c, Style::LineMarkers));
            panel.lines.push(Line::unlabelled(bound, c, Style::Hollow));
            let iid: Vec<(f64, f64)> = lambdas
                .iter()
                .map(|&l| (l, crate::results::stats::iid_false_alarm_prob(2.0 * normal_sf(l), hv as u32, armed, 6)))
                .filter(|p| p.1 > 1e-9)
                .collect();
            panel.lines.push(Line::unlabelled(iid, c, Style::Dashed));
            if hv > 1.0 {
                let fitted: Vec<(f64, f64)> = lambdas
                    .iter()
                    .filter_map(|&l| {
                        Some((l, crate::results::stats::iid_false_alarm_prob(p_measured(l)?, hv as u32, armed, 6)))
                    })
                    .filter(|p| p.1 > 1e-9)
                    .collect();
                panel.lines.push(Line::unlabelled(fitted, c, Style::Solid));
            }
        }
        panel.lines.push(Line::key("measured: false alarms seen", Style::Markers));
        panel.lines.push(Line::key(HOLLOW_KEY, Style::Hollow));
        panel.lines.push(Line::key("exact i.i.d. N(0, 1) chain", Style::Dashed));
        panel.lines.push(Line::key("the chain with p from the h = 1 runs (no markers)", Style::Solid));
        panel.remarks.extend(h_remark(&hs, &all_h));
        figs.push(Figure {
            name: format!("false_alarms_vs_lambda{suffix}"),
            title: format!(
                "{title}: false-alarm probability per episode against λ, measured and from the i.i.d. chain"
            ),
            panels: vec![panel],
            columns: 1,
        });
    }
    Ok(figs)
}

/// Post-fault error against chattering along a swept K2 (or φ), per fault
/// magnitude.
fn gain_figures(study: &str, cells: &CellTable, dir: &Path) -> anyhow::Result<Vec<Figure>> {
    let names = cells.names();
    if names.iter().any(|n| n == "controller.switching") {
        return switching_figures(study, cells, dir); // paired against never switching instead
    }
    let Some(param) = ["controller.k2", "controller.phi"].into_iter().find(|n| names.iter().any(|x| x == n)) else {
        return Ok(Vec::new());
    };
    let runs = RunColumns::read(&dir.join("runs.parquet"), &["fault_magnitude", "rms_err_post_xyz", "tau_tv_q1"])?;
    let (cell, magnitude, err, tv) =
        (&runs.cell, runs.get("fault_magnitude"), runs.get("rms_err_post_xyz"), runs.get("tau_tv_q1"));
    let (gain_of, kind_of, case_of) = (cells.nums(param)?, cells.strs("fault_type")?, cells.strs("case")?);
    // Groups: (fault type, magnitude bin, case).
    let mut groups: BTreeMap<(String, usize, String), Vec<usize>> = BTreeMap::new();
    let mut centre_of: BTreeMap<(String, usize), f64> = BTreeMap::new();
    let mut kinds: Vec<String> = kind_of.clone();
    kinds.sort();
    kinds.dedup();
    for k in &kinds {
        let rows: Vec<usize> = (0..cell.len()).filter(|&r| kind_of[cell[r] as usize] == *k).collect();
        let mags: Vec<f64> = rows.iter().map(|&r| magnitude[r]).collect();
        let (centres, bin) = crate::results::stats::magnitude_bins(&mags);
        for (r, b) in rows.iter().zip(bin) {
            groups.entry((k.clone(), b, case_of[cell[*r] as usize].clone())).or_default().push(*r);
            centre_of.insert((k.clone(), b), centres.get(b).copied().unwrap_or(f64::NAN));
        }
    }
    let short = param.trim_start_matches("controller.");
    // One panel per fault (type, magnitude), one line per case.
    let mut panels: BTreeMap<(String, usize), Panel> = BTreeMap::new();
    let cases: Vec<String> = {
        let mut c: Vec<String> = groups.keys().map(|k| k.2.clone()).collect();
        c.sort();
        c.dedup();
        c
    };
    let gain = |r: usize| gain_of[cell[r] as usize];
    for ((k, b, l), rows) in &groups {
        let m = centre_of.get(&(k.clone(), *b)).copied().unwrap_or(f64::NAN);
        let title = if k == "none" { "no fault".to_string() } else { format!("{k} fault, magnitude {m:.3e}") };
        let p = panels.entry((k.clone(), *b)).or_insert_with(|| {
            Panel::new(
                title,
                lin("torque total variation, joint 1 (N·m)"),
                lin("RMS true task-space error after the onset (mm)"),
            )
        });
        let gains = sorted_distinct(rows.iter().map(|&r| gain(r)));
        let mut pts = Vec::new();
        for (gi, &g) in gains.iter().enumerate() {
            let sel: Vec<usize> = rows.iter().filter(|&&r| gain(r) == g).copied().collect();
            let mean = |v: &[f64]| {
                let x: Vec<f64> = sel.iter().map(|&r| v[r]).filter(|x| !x.is_nan()).collect();
                (!x.is_empty()).then(|| x.iter().sum::<f64>() / x.len() as f64)
            };
            if let (Some(t), Some(e)) = (mean(tv), mean(err)) {
                pts.push((t, 1e3 * e));
                if gi == 0 || gi + 1 == gains.len() {
                    p.notes.push((t, 1e3 * e, format!(" {short}={g}")));
                }
            }
        }
        let c = cases.iter().position(|x| x == l).unwrap_or(0);
        p.lines.push(Line::new(l.clone(), pts, c, Style::LineMarkers));
    }
    let panels: Vec<Panel> = panels.into_values().collect();
    let columns = panels.len().min(3);
    Ok(vec![Figure {
        name: "gains".into(),
        title: format!(
            "{study}: tracking error after the fault against chattering (torque total variation) along {short}, cell means per fault and case"
        ),
        panels,
        columns,
    }])
}

/// A study that sweeps `controller.switching` with `never` among its
/// values: the regret of every other rule against never switching, paired
/// replicate by replicate (equal `rng_key`, the same fault, law, φ, K2 and
/// oracle delay), as the mean difference of the RMS true task-space error
/// after the fault with its 95 % t interval: against K2 per fault case and
/// law (oracle at delay 0 and the detector), and against the oracle delay
/// per fault case and law at each K2.
fn switching_figures(study: &str, cells: &CellTable, dir: &Path) -> anyhow::Result<Vec<Figure>> {
    let switching = cells.strs("controller.switching")?;
    if !switching.iter().any(|s| s == "never") {
        return Ok(Vec::new());
    }
    let names = cells.names();
    let has = |n: &str| names.iter().any(|x| x == n);
    let num =
        |n: &str| -> anyhow::Result<Vec<f64>> { if has(n) { cells.nums(n) } else { Ok(vec![f64::NAN; cells.len()]) } };
    let (k2, delay, phi) = (num("controller.k2")?, num("controller.oracle_delay")?, num("controller.phi")?);
    let law = if has("controller.law") { cells.strs("controller.law")? } else { vec!["sign".to_string(); cells.len()] };
    let case = cells.strs("case")?;
    let runs = RunColumns::read(&dir.join("runs.parquet"), &["rng_key", "rms_err_post_xyz"])?;
    let (cell, key, err) = (&runs.cell, runs.get("rng_key"), runs.get("rms_err_post_xyz"));
    // The law as drawn: the sign law ignores φ.
    let law_label = |c: usize| if law[c] == "sat" { format!("sat φ = {}", phi[c]) } else { law[c].clone() };
    let bits = |x: f64| x.to_bits();
    type Group = (String, String, u64, u64);
    let group_of: Vec<Group> =
        (0..cells.len()).map(|c| (case[c].clone(), law_label(c), bits(k2[c]), bits(delay[c]))).collect();
    let mut never: std::collections::HashMap<(&Group, u64), f64> = Default::default();
    for r in 0..cell.len() {
        let c = cell[r] as usize;
        if switching[c] == "never" && !err[r].is_nan() {
            never.insert((&group_of[c], key[r] as u64), err[r]);
        }
    }
    // Paired differences per (group, rule).
    let mut diffs: BTreeMap<(Group, String), Vec<f64>> = BTreeMap::new();
    for r in 0..cell.len() {
        let c = cell[r] as usize;
        if switching[c] == "never" || err[r].is_nan() {
            continue;
        }
        if let Some(base) = never.get(&(&group_of[c], key[r] as u64)) {
            diffs.entry((group_of[c].clone(), switching[c].clone())).or_default().push(1e3 * (err[r] - base));
        }
    }
    // (mean, lo, hi) of the paired differences of `rule` along `xs`, the group at x from `at`.
    let series = |xs: &[f64], at: &dyn Fn(f64) -> Group, rule: &str| -> [Vec<(f64, f64)>; 3] {
        let mut out: [Vec<(f64, f64)>; 3] = Default::default();
        for &x in xs {
            if let Some(t) =
                diffs.get(&(at(x), rule.to_string())).and_then(|d| crate::results::stats::paired_t(d, 0.95))
            {
                out[0].push((x, t.mean));
                out[1].push((x, t.lo));
                out[2].push((x, t.hi));
            }
        }
        out
    };
    let mut cases: Vec<String> = case.clone();
    cases.sort();
    cases.dedup();
    // A case whose every run lost control has nothing to compare after the
    // onset: its panels are drawn empty and say so, never left out.
    let mut kept: std::collections::HashSet<&str> = Default::default();
    for r in 0..cell.len() {
        if !err[r].is_nan() {
            kept.insert(case[cell[r] as usize].as_str());
        }
    }
    const ALL_LOST: &str =
        "every run of this case lost control: no post-fault error to compare (loss_of_control_prob in summary.csv)";
    let mut laws: Vec<String> = (0..cells.len()).map(law_label).collect();
    laws.sort();
    laws.dedup();
    let k2s = sorted_distinct(k2.iter().copied());
    let delays = sorted_distinct(delay.iter().copied());
    let first_delay = delays.first().copied().unwrap_or(f64::NAN);
    let mut figs = Vec::new();
    // Regret against K2.
    let mut panels = Vec::new();
    for c in &cases {
        for l in &laws {
            let mut p = Panel::new(
                format!("{c}, {l}"),
                log("K2, the gain after the switch (rad/s² or m/s²)"),
                lin("Δ RMS true error after the onset vs never (mm)"),
            );
            for (ri, rule) in ["oracle", "detector", "tracking", "either"].iter().enumerate() {
                let d0 = if delays.is_empty() { f64::NAN } else { first_delay };
                let pts = series(&k2s, &|g| (c.clone(), l.clone(), bits(g), bits(d0)), rule);
                if !pts[0].is_empty() {
                    p.band(*rule, ri, pts);
                }
            }
            p.lines.push(Line::new("no difference", k2s.iter().map(|&g| (g, 0.0)).collect(), NEUTRAL, Style::Solid));
            if !kept.contains(c.as_str()) {
                p.remarks.push(ALL_LOST.into());
                panels.push(p);
            } else if p.lines.len() > 1 {
                panels.push(p);
            }
        }
    }
    if k2s.len() > 1 && !panels.is_empty() {
        figs.push(Figure {
            name: "regret_vs_k2".into(),
            title: format!(
                "{study}: regret against K2, the RMS true error after the fault under each switching rule minus never switching, paired by replicate (shaded: 95 % t); the oracle at delay {first_delay} s"
            ),
            columns: laws.len().clamp(1, 3),
            panels,
        });
    }
    // Regret of the oracle against its delay.
    if delays.len() > 1 {
        let mut panels = Vec::new();
        for c in &cases {
            for l in &laws {
                let mut p = Panel::new(
                    format!("{c}, {l}"),
                    lin("oracle delay d (s)"),
                    lin("Δ RMS true error after the onset vs never (mm)"),
                );
                for (gi, &g) in k2s.iter().enumerate() {
                    let pts = series(&delays, &|d| (c.clone(), l.clone(), bits(g), bits(d)), "oracle");
                    if !pts[0].is_empty() {
                        p.band(format!("K2 = {g}"), gi, pts);
                    }
                }
                if !kept.contains(c.as_str()) {
                    p.lines.push(Line::new(
                        "no difference",
                        delays.iter().map(|&d| (d, 0.0)).collect(),
                        NEUTRAL,
                        Style::Solid,
                    ));
                    p.remarks.push(ALL_LOST.into());
                    panels.push(p);
                } else if !p.lines.is_empty() {
                    panels.push(p);
                }
            }
        }
        if !panels.is_empty() {
            figs.push(Figure {
                name: "regret_vs_oracle_delay".into(),
                title: format!(
                    "{study}: regret against the oracle's delay, the RMS true error after the fault when the oracle switches d s after the onset minus never switching, paired by replicate, per K2 (shaded: 95 % t)"
                ),
                columns: laws.len().clamp(1, 3),
                panels,
            });
        }
    }
    Ok(figs)
}
