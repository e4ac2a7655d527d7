//! The controller's figures: the gain trade-off of a swept K2 or φ, and the
//! paired regret of switching rules.

use super::*;

/// Post-fault error against chattering along a swept K2 (or φ), per fault
/// magnitude.
pub(super) fn gain_figures(study: &str, cells: &CellTable, dir: &Path) -> anyhow::Result<Vec<Figure>> {
    let names = cells.names();
    if !RunColumns::kept(dir) {
        return Ok(Vec::new()); // every figure here is drawn per run
    }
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
pub(super) fn switching_figures(study: &str, cells: &CellTable, dir: &Path) -> anyhow::Result<Vec<Figure>> {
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
