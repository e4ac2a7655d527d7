//! What a run warns of, by kind: the terminal gets one line per kind with
//! the cells counted and the first named; `DIR/warnings.txt` every warning
//! in full.

use std::path::Path;

use super::text::wrap;

/// The kinds of warning a run gives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A cell's arm or clock is not its net's.
    Net,
    /// A fault-free cell's false-alarm hazard is not constant.
    Hazard,
    /// A fault-free cell's residual is not unit white noise in units of σ̂_r.
    Residual,
    /// A cell's M̄ leaves the range that keeps the time-delay estimate stable.
    Controller,
}

impl Kind {
    /// The kind in a few words, and what to do.
    fn gist(self) -> &'static str {
        match self {
            Kind::Net => {
                "arm or clock is not their net's, so their residual holds that model error too (train a net from studies/training.toml: `scara-mc train`)"
            }
            Kind::Hazard => {
                "false-alarm hazard is not constant, so false alarms per hour depend on the part of the episode watched"
            }
            Kind::Controller => "controller may not hold their arm",
            Kind::Residual => {
                "fault-free residual is not unit white noise in units of σ̂_r, so λ is not in standard deviations (calibrate λ with [evaluate])"
            }
        }
    }
}

/// One warning: its kind, the cell it is about, and the whole text.
#[derive(Clone, Debug)]
pub struct Warning {
    pub kind: Kind,
    pub cell: String,
    pub text: String,
}

/// The study's own warnings (cells whose arm or clock is not their net's).
pub fn of_study(study: &crate::study::Study) -> Vec<Warning> {
    let of = |kind: Kind, list: &[(String, String)]| -> Vec<Warning> {
        list.iter().map(|(cell, text)| Warning { kind, cell: cell.clone(), text: text.clone() }).collect()
    };
    let mut out = of(Kind::Controller, &study.mbar_warnings);
    out.extend(of(Kind::Net, &study.warnings));
    out
}

/// One line per kind (wrapped at the width): how many cells, the first,
/// what it means, and where the full list is.
pub fn grouped(warnings: &[Warning], file: Option<&Path>) -> Vec<String> {
    let mut lines = Vec::new();
    for kind in [Kind::Controller, Kind::Net, Kind::Hazard, Kind::Residual] {
        let of: Vec<&Warning> = warnings.iter().filter(|w| w.kind == kind).collect();
        let Some(first) = of.first() else { continue };
        let cells = if of.len() == 1 {
            format!("cell {}:", first.cell)
        } else {
            format!("{} cells (first {}):", of.len(), first.cell)
        };
        let whose = if of.len() == 1 { "its" } else { "their" };
        // The controller's range is the point of its warning: the first one's text.
        let gist = match kind {
            Kind::Controller => format!("{}: {}", kind.gist().replace("their", whose), first.text),
            _ => kind.gist().replace("their", whose),
        };
        let place = file.map_or(String::new(), |f| format!("; every one in {}", f.display()));
        lines.extend(wrap(&format!("warning: {cells} {gist}{place}"), 4));
    }
    lines
}

/// warnings.txt: every warning in full, one per line.
pub fn file_text(warnings: &[Warning]) -> String {
    warnings.iter().map(|w| format!("warning: cell {}: {}\n", w.cell, w.text)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_per_kind_within_the_width() {
        let w = |kind, i: usize| Warning { kind, cell: format!("c{i} noise.sigma=1e-6"), text: "x".repeat(400) };
        let all: Vec<Warning> = (0..10).map(|i| w(Kind::Hazard, i)).chain([w(Kind::Net, 99)]).collect();
        let lines = grouped(&all, Some(Path::new("out/warnings.txt")));
        assert!(lines.iter().all(|l| l.chars().count() <= crate::results::text::WIDTH), "{lines:#?}");
        let starts: Vec<&String> = lines.iter().filter(|l| l.starts_with("warning:")).collect();
        assert_eq!(starts.len(), 2, "{lines:#?}");
        assert!(
            starts[0].contains("cell c99") && starts[0].contains("not its net's, so its residual"),
            "{}",
            starts[0]
        );
        assert!(starts[1].contains("10 cells (first c0"), "{}", starts[1]);
        assert_eq!(file_text(&all).lines().count(), 11);
    }
}
