//! The detector's operating characteristic from cells of the threshold
//! rule at several h or λ, beside the analytic i.i.d. baseline.

use super::*;

/// The folder's study name and control period from its run.json: the
/// folder's path and the default period where it has none (or, for the
/// period, was written before run.json recorded it).
pub(super) fn run_record(dir: &Path) -> (String, Real) {
    let meta = std::fs::read_to_string(dir.join("run.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .unwrap_or_default();
    let study = meta["study"].as_str().map_or_else(|| dir.display().to_string(), String::from);
    (study, meta["control_period"].as_f64().unwrap_or(CONTROL_PERIOD))
}

/// The upper end of the 95 % exact (Garwood) interval of a rate with no
/// events in `hours`, where such a cell is drawn (3.689 / hours).
pub(super) fn zero_event_bound(hours: f64) -> f64 {
    crate::results::stats::garwood(0.0, hours, 0.95).1
}

/// One point of an operating characteristic: (false alarms per hour, drawn
/// at its bound, λ, mean delay, detection probability).
pub(super) type OcPoint = (f64, bool, f64, Option<f64>, f64);

/// The detector figures, one set per combination of the swept fields other
/// than h, λ and the fault's (e.g. one per residual generator).
pub(super) fn detector_figures(study: &str, cells: &CellTable, dir: &Path, ts: Real) -> anyhow::Result<Vec<Figure>> {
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
pub(super) fn detector_group(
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
            .map(|l| (l, crate::results::stats::iid_false_alarms_per_hour(l, hv as u32, ts)))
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
    if !RunColumns::kept(dir) {
        return Ok(figs);
    }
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
