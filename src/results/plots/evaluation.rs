//! Figures of a one-pass evaluation (detection.parquet): false alarms
//! against λ per h, the matched false-alarm curves, detection at λ*(h).

use super::*;

/// Below this many detections a mean delay's line is dashed.
pub const THIN_DETECTIONS: f64 = 5.0;

/// The legend of a hollow marker.
pub(super) const HOLLOW_KEY: &str = "no false alarm seen: drawn at the 95 % upper bound";

/// The false-alarm targets (per hour) the matched-rate figures sweep.
pub const TARGETS_PER_HOUR: [f64; 13] = [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0];

/// The confidence of the calibration the matched-rate figures draw.
pub(super) const CALIBRATION_CONFIDENCE: f64 = 0.95;

/// What the matched-rate panels leave out: the targets no drawn h has a λ*
/// for, and why (λ* needs the one-sided upper bound of the fault-free rate
/// at or below the target): a fault-free exposure too short to show so low
/// a rate even without a false alarm, or an evaluated λ grid whose largest
/// value still alarms too often.
pub(super) fn unsupported_targets(part: &DataFrame, hs: &[f64], supported: &[f64]) -> anyhow::Result<Vec<String>> {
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
pub(super) fn evaluation_figures(study: &str, det: &DataFrame, ts: Real) -> anyhow::Result<Vec<Figure>> {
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
