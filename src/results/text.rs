//! Text a person reads in a terminal: aligned tables, group headings and
//! numbers in one format per quantity, no line wider than [`WIDTH`].

/// The widest line any command prints.
pub const WIDTH: usize = 120;

/// A table of text cells: the first column left-aligned, the rest right.
pub struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    pub fn new(header: &[&str]) -> Table {
        Table { header: header.iter().map(|h| h.to_string()).collect(), rows: Vec::new() }
    }

    pub fn row(&mut self, cells: Vec<String>) {
        self.rows.push(cells);
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The lines, each indented by `indent` spaces.
    pub fn lines(&self, indent: usize) -> Vec<String> {
        let n = self.header.len();
        let mut w: Vec<usize> = self.header.iter().map(|h| h.chars().count()).collect();
        for r in &self.rows {
            for (k, c) in r.iter().enumerate().take(n) {
                w[k] = w[k].max(c.chars().count());
            }
        }
        let line = |cells: &[String]| {
            let mut s = " ".repeat(indent);
            for (k, c) in cells.iter().enumerate().take(n) {
                let pad = w[k] - c.chars().count();
                if k == 0 {
                    s += c;
                    s += &" ".repeat(pad);
                } else {
                    s += "  ";
                    s += &" ".repeat(pad);
                    s += c;
                }
            }
            fit(s.trim_end())
        };
        std::iter::once(line(&self.header)).chain(self.rows.iter().map(|r| line(r))).collect()
    }
}

/// `line` cut to [`WIDTH`] characters (an ellipsis marks the cut).
pub fn fit(line: &str) -> String {
    if line.chars().count() <= WIDTH {
        return line.to_string();
    }
    let mut s: String = line.chars().take(WIDTH - 1).collect();
    s.push('…');
    s
}

/// `text` broken at spaces into lines of at most [`WIDTH`] characters, the
/// lines after the first indented by `indent` spaces.
pub fn wrap(text: &str, indent: usize) -> Vec<String> {
    let mut lines = Vec::new();
    // The text's own indent is kept on its first line.
    let lead = text.len() - text.trim_start_matches(' ').len();
    let mut current = " ".repeat(lead);
    for word in text[lead..].split(' ') {
        let len = current.chars().count();
        if !current.trim().is_empty() && len + 1 + word.chars().count() > WIDTH {
            lines.push(std::mem::take(&mut current));
            current = " ".repeat(indent);
        }
        if !current.trim().is_empty() {
            current.push(' ');
        }
        current += word;
    }
    if !current.trim().is_empty() {
        lines.push(current);
    }
    lines.into_iter().map(|l| fit(&l)).collect()
}

/// A group's fields as a heading: `noise.sigma = 1e-6, residual.generator = parallel`.
pub fn heading(fields: &[(String, String)]) -> String {
    fields.iter().map(|(k, v)| format!("{k} = {v}")).collect::<Vec<_>>().join(", ")
}

/// A value with `digits` decimals, or `-`.
pub fn num(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.digits$}"),
        Some(x) if x == f64::INFINITY => "∞".into(),
        _ => "-".into(),
    }
}

/// `m [lo, hi]` with `digits` decimals, or `-`.
pub fn with_interval(m: Option<f64>, lo: Option<f64>, hi: Option<f64>, digits: usize) -> String {
    match m.filter(|x| x.is_finite()) {
        None => "-".to_string(),
        Some(_) => format!("{} [{}, {}]", num(m, digits), num(lo, digits), num(hi, digits)),
    }
}

/// A probability as a percentage with its interval: `34.2 % [30.1, 38.5]`.
/// Each number gets the decimals that keep it off 0 and 100 where it is
/// not exactly there (99.998, not 100.0).
pub fn percent(p: f64, lo: f64, hi: f64) -> String {
    let show = |x: f64| {
        let mut d = 1;
        while d < 6 {
            let t = format!("{:.d$}", 100.0 * x);
            let rounded: f64 = t.parse().unwrap_or(0.0);
            if (rounded == 100.0 && x < 1.0) || (rounded == 0.0 && x > 0.0) {
                d += 1;
            } else {
                return t;
            }
        }
        format!("{:.d$}", 100.0 * x)
    };
    format!("{} % [{}, {}]", show(p), show(lo), show(hi))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_align_and_never_pass_the_width() {
        let mut t = Table::new(&["h", "λ*"]);
        t.row(vec!["10".into(), "4.5".into()]);
        t.row(vec!["1".into(), "18".into()]);
        assert_eq!(t.lines(2), vec!["  h    λ*", "  10  4.5", "  1    18"]);
        let mut wide = Table::new(&["a", "b"]);
        wide.row(vec!["x".repeat(200), "y".into()]);
        assert!(wide.lines(0).iter().all(|l| l.chars().count() <= WIDTH));
    }

    #[test]
    fn percentages_never_round_onto_0_or_100_where_they_are_not() {
        assert_eq!(percent(1.0, 0.99998, 1.0), "100.0 % [99.998, 100.0]");
        assert_eq!(percent(0.0, 0.0, 0.00004), "0.0 % [0.0, 0.004]");
        assert_eq!(percent(0.342, 0.301, 0.385), "34.2 % [30.1, 38.5]");
    }

    #[test]
    fn wrapped_text_keeps_every_word_within_the_width() {
        let text = (0..100).map(|i| format!("word{i}")).collect::<Vec<_>>().join(" ");
        let lines = wrap(&text, 4);
        assert!(lines.len() > 1);
        assert!(lines.iter().all(|l| l.chars().count() <= WIDTH));
        assert!(lines[1].starts_with("    word"));
        let back: Vec<&str> = lines.iter().flat_map(|l| l.split_whitespace()).collect();
        assert_eq!(back.len(), 100);
    }
}
