//! The drawing: a [`Figure`] of [`Panel`]s of [`Line`]s, laid out with its
//! keys beside the plotting areas, to SVG and PNG (plotters). Every figure
//! family builds data and hands it here.

use super::*;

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
    pub(super) fn unlabelled(points: Vec<(f64, f64)>, color: usize, style: Style) -> Line {
        Line { label: None, points, color, style }
    }
    /// A legend entry only (no data), in the neutral colour.
    pub(super) fn key(label: impl Into<String>, style: Style) -> Line {
        Line::new(label, Vec::new(), NEUTRAL, style)
    }
}

#[derive(Clone, Debug)]
pub struct Axis {
    pub label: String,
    pub log: bool,
}

pub(super) fn lin(label: &str) -> Axis {
    Axis { label: label.into(), log: false }
}

pub(super) fn log(label: &str) -> Axis {
    Axis { label: label.into(), log: true }
}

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
    pub(super) fn new(title: impl Into<String>, x: Axis, y: Axis) -> Panel {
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
    pub(super) fn band(&mut self, label: impl Into<String>, color: usize, series: [Vec<(f64, f64)>; 3]) {
        self.band_above(label, color, series, f64::NEG_INFINITY);
    }

    /// The last line drawn dashed, under `label` (a line that rests on little data).
    pub(super) fn dash_last(&mut self, label: String) {
        if let Some(l) = self.lines.last_mut() {
            l.style = Style::Dashed;
            l.label = Some(label);
        }
    }

    /// [`Panel::band`] of a quantity that cannot be negative (a delay): the
    /// interval's lower end is clamped at 0.
    pub(super) fn band_nonnegative(&mut self, label: impl Into<String>, color: usize, series: [Vec<(f64, f64)>; 3]) {
        self.band_above(label, color, series, 0.0);
    }

    pub(super) fn band_above(
        &mut self,
        label: impl Into<String>,
        color: usize,
        [mean, lo, hi]: [Vec<(f64, f64)>; 3],
        floor: f64,
    ) {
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

pub(super) const PALETTE: [RGBColor; 10] = [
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
pub(super) const NEUTRAL: usize = 7;

/// The opacity of a shaded interval.
pub(super) const BAND_ALPHA: f64 = 0.18;

/// The embedded font (DejaVu Sans, see assets/DejaVuSans-LICENSE.txt): the
/// PNGs need glyphs, and no system font lookup is wanted.
pub(super) fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let font: &'static [u8] = include_bytes!("../../../assets/DejaVuSans.ttf");
        if plotters::style::register_font("sans-serif", FontStyle::Normal, font).is_err() {
            panic!("the embedded font does not parse");
        }
    });
}

pub(super) fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing a figure: {e:?}")
}

pub(super) fn tick(v: f64, log: bool) -> String {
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

pub(super) fn axis_value(v: f64, log: bool) -> Option<f64> {
    let t = if log { (v > 0.0).then(|| v.log10())? } else { v };
    t.is_finite().then_some(t)
}

pub(super) fn range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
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
pub(super) fn axis_range(values: impl Iterator<Item = f64>, log: bool) -> (std::ops::Range<f64>, usize) {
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
pub(super) const PANEL_W: u32 = 560;

pub(super) const PANEL_H: u32 = 400;

/// The legend column: the key's icon, the gap after it, the widest text.
pub(super) const KEY_ICON: i32 = 30;

pub(super) const KEY_GAP: i32 = 8;

pub(super) const KEY_TEXT_MAX: u32 = 200;

pub(super) const KEY_REMARK_MIN: u32 = 150;

pub(super) const KEY_FONT: f64 = 13.0;

pub(super) const KEY_LINE: i32 = 16;

pub(super) const TITLE_FONT: f64 = 20.0;

pub(super) const TITLE_LINE: u32 = 26;

/// The width of `text` in the embedded font, in pixels.
pub(super) fn text_width(text: &str, size: f64) -> u32 {
    ("sans-serif", size)
        .into_font()
        .box_size(text)
        .map(|(w, _)| w)
        .unwrap_or_else(|_| (text.chars().count() as f64 * size * 0.6) as u32)
}

/// `text` in lines no wider than `max` pixels, broken at spaces.
pub(super) fn wrap(text: &str, size: f64, max: u32) -> Vec<String> {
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
pub(super) struct Layout {
    key_text: u32,
    title: Vec<String>,
    size: (u32, u32),
}

impl Layout {
    pub(super) fn of(fig: &Figure) -> Layout {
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
    pub(super) fn key_width(key_text: u32) -> u32 {
        if key_text == 0 { 0 } else { (4 + KEY_ICON + KEY_GAP) as u32 + key_text + 14 }
    }
    pub(super) fn title_height(lines: usize) -> u32 {
        12 + TITLE_LINE * lines as u32
    }
}

/// A hollow ▽ centred on the origin, in pixel offsets.
pub(super) const HOLLOW: [(i32, i32); 4] = [(-6, -4), (6, -4), (0, 6), (-6, -4)];

pub(super) fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: &Figure) -> anyhow::Result<()>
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
pub(super) fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel) -> anyhow::Result<()>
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
pub(super) fn draw_key<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    text_w: u32,
) -> anyhow::Result<()>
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
pub(super) fn size(fig: &Figure) -> (u32, u32) {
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
pub(super) fn png(fig: &Figure) -> anyhow::Result<Vec<u8>> {
    let (w, h) = size(fig);
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    draw(BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area(), fig)?;
    let image = image::RgbImage::from_raw(w, h, rgb).context("the figure's pixels")?;
    let mut bytes = std::io::Cursor::new(Vec::new());
    image.write_to(&mut bytes, image::ImageOutputFormat::Png)?;
    Ok(bytes.into_inner())
}
