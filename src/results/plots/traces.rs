//! The traced runs: each traced instance's path, errors and residuals,
//! with the fault's onset, the first alarm and the switch marked.

use super::*;

/// Traced instances drawn, at most (the rest stay in traces.parquet).
pub const MAX_TRACE_FIGURES: usize = 12;

pub(super) fn trace_figures(study: &str, df: &DataFrame) -> anyhow::Result<Vec<Figure>> {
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
