//! Validation of one cell's configuration: every field's range, with the
//! field and the reason in each refusal.

use super::*;

pub(super) type Check = Result<(), FieldError>;

pub(super) fn positive(field: &str, v: Real) -> Check {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be a positive number, got {v}")))
    }
}

pub(super) fn non_negative(field: &str, v: Real) -> Check {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be zero or positive, got {v}")))
    }
}

pub(super) fn each(field: &str, v: &PerJoint, check: fn(&str, Real) -> Check) -> Check {
    v.get().iter().try_for_each(|&x| check(field, x))
}

/// A fixed or drawn value: every value a draw can give must pass `check`.
fn param(field: &str, p: &Param, check: fn(&str, Real) -> Check) -> Check {
    p.check(field, |v| check(field, v).map_err(|e| e.reason))
}

/// [`param`] of element `n` of a list (`field.n` in a refusal, the name
/// written out only then: a study of many cells checks many).
fn param_at(field: &str, n: usize, p: &Param, check: fn(&str, Real) -> Check) -> Check {
    param(field, p, check).or_else(|_| param(&format!("{field}.{n}"), p, check))
}

/// Each joint's fixed or drawn value (`field.1` … `field.3` in refusals).
fn each_drawn(field: &str, v: &JointParam, check: fn(&str, Real) -> Check) -> Check {
    (0..3).try_for_each(|j| param_at(field, j + 1, v.joint(j), check))
}

/// The arm's numbers: positive lengths, masses and inertias; each centre
/// of mass on its link for every draw; g finite and not negative.
fn check_arm(p: &PlantSection) -> Check {
    let all = |field: &str, v: &[Param]| -> Check {
        v.iter().enumerate().try_for_each(|(i, x)| param_at(field, i + 1, x, positive))
    };
    all("plant.link_lengths", &p.link_lengths)?;
    all("plant.masses", &p.masses)?;
    all("plant.inertias", &p.inertias)?;
    for (i, (lc, a)) in p.com_distances.iter().zip(&p.link_lengths).enumerate() {
        param_at("plant.com_distances", i + 1, lc, non_negative)?;
        let ([_, lc_hi], [a_lo, _]) = (lc.range(), a.range());
        if lc_hi > a_lo {
            let n = i + 1;
            let reason = if lc.is_drawn() || a.is_drawn() {
                format!(
                    "must lie on its link for every draw, at most the smallest plant.link_lengths.{n} a draw gives ({a_lo} m), got up to {lc_hi}"
                )
            } else {
                format!("must lie on its link, from 0 to plant.link_lengths.{n} = {a_lo} m, got {lc_hi}")
            };
            return Err(FieldError::new(format!("plant.com_distances.{n}"), reason));
        }
    }
    param("plant.gravity", &p.gravity, non_negative)
}

/// The clock of a study or a training file (`section` names its fields): a
/// positive episode of at most MAX_EPISODE, a control period in range, a
/// whole number of periods and at most MAX_STEPS of them, t_arm inside it.
pub(crate) fn check_clock(section: &str, episode: Real, ts: Real, t_arm: Real) -> Check {
    let field = |name: &str| format!("{section}.{name}");
    let fail = |f: String, r: String| Err(FieldError::new(f, r));
    positive(&field("episode"), episode)?;
    if episode > MAX_EPISODE {
        return fail(field("episode"), format!("must be at most {MAX_EPISODE} s, got {episode}"));
    }
    if !(ts.is_finite() && CONTROL_PERIOD_RANGE.contains(&ts)) {
        let (lo, hi) = (CONTROL_PERIOD_RANGE.start(), CONTROL_PERIOD_RANGE.end());
        return fail(field("control_period"), format!("must be from {lo} to {hi} s, got {ts}"));
    }
    let k = episode / ts;
    if (k - k.round()).abs() > 1e-6 {
        return fail(
            field("episode"),
            format!("must be a whole number of control periods ({section}.control_period = {ts} s), got {episode}"),
        );
    }
    if k.round() > MAX_STEPS {
        return fail(
            field("episode"),
            format!(
                "{episode} s at {ts} s a step is {} control steps; at most {MAX_STEPS} are allowed (a shorter episode or a longer period)",
                k.round()
            ),
        );
    }
    non_negative(&field("t_arm"), t_arm)?;
    if t_arm >= episode {
        return fail(field("t_arm"), format!("must be below the episode length {episode} s"));
    }
    Ok(())
}

/// A fixed arm (a training file's `[plant]`) under the study's arm checks.
pub(crate) fn check_fixed_arm(p: &PlantParams) -> Check {
    let f = Param::Fixed;
    check_arm(&PlantSection {
        link_lengths: [f(p.a1), f(p.a2)],
        com_distances: [f(p.lc1), f(p.lc2)],
        masses: [f(p.m1), f(p.m2), f(p.m3)],
        inertias: [f(p.i1), f(p.i2), f(p.i3)],
        gravity: f(p.gravity),
        ..PlantSection::default()
    })
}

pub(super) fn validate(c: &CellConfig) -> Check {
    let s = &c.study;
    let fail = |f: &str, r: String| Err(FieldError::new(f, r));
    if s.replicates == 0 {
        return fail("study.replicates", "must be at least 1".into());
    }
    positive("study.deadline", s.deadline)?;
    check_clock("study", s.episode, s.control_period, s.t_arm)?;
    if !(1..=1000).contains(&s.substeps) {
        return fail("study.substeps", format!("must be between 1 and 1000, got {}", s.substeps));
    }

    let t = &c.trajectory;
    positive("trajectory.radius", t.radius)?;
    for (name, v) in [
        ("trajectory.theta0", t.theta0),
        ("trajectory.phi0", t.phi0),
        ("trajectory.omega_theta", t.omega_theta),
        ("trajectory.omega_phi", t.omega_phi),
    ] {
        if !v.is_finite() {
            return fail(name, "must be finite".into());
        }
    }
    if t.center.iter().any(|v| !v.is_finite()) {
        return fail("trajectory.center", "must be finite".into());
    }
    match t.kind {
        PathKind::Sphere if !t.waypoints.is_empty() => {
            return fail(
                "trajectory.waypoints",
                "belongs to trajectory.kind = \"waypoints\" (this cell's is \"sphere\")".into(),
            );
        }
        PathKind::Sphere => {}
        PathKind::Waypoints => {
            if t.waypoints.len() < 2 {
                return fail(
                    "trajectory.waypoints",
                    format!("a cycle needs at least two waypoints, got {}", t.waypoints.len()),
                );
            }
            if let Some(i) = t.waypoints.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
                return fail(&format!("trajectory.waypoints.{}", i + 1), "must be finite".into());
            }
            if !(t.segment_time.is_finite() && t.segment_time >= s.control_period) {
                return fail(
                    "trajectory.segment_time",
                    format!("must be at least one control period ({} s), got {}", s.control_period, t.segment_time),
                );
            }
            non_negative("trajectory.dwell", t.dwell)?;
        }
    }

    check_arm(&c.plant)?;
    let m3 = c.plant.masses[2].range()[0];
    c.plant.payload.check("plant.payload", |v| {
        if v > -m3 {
            Ok(())
        } else {
            Err(format!("must exceed −m3 = −{m3} kg (the quill needs positive mass), got {v}"))
        }
    })?;
    each_drawn("plant.friction", &c.plant.friction, non_negative)?;
    for (name, v) in [
        ("plant.disturbance_offset", &c.plant.disturbance_offset),
        ("plant.disturbance_amplitude", &c.plant.disturbance_amplitude),
    ] {
        if v.get().iter().any(|x| !x.is_finite()) {
            return fail(name, "must be finite".into());
        }
    }
    each("plant.disturbance_freq", &c.plant.disturbance_freq, non_negative)?;
    each_drawn("noise.sigma", &c.noise.sigma, non_negative)?;
    for (j, &r) in c.noise.resolution.get().iter().enumerate() {
        // f32 must hold r and 1/r as normal numbers on every engine.
        if !(r == 0.0 || (r.is_finite() && (1e-9..=1.0).contains(&r))) {
            return fail(
                &format!("noise.resolution.{}", j + 1),
                format!("must be 0 (no encoder) or from 1e-9 to 1, got {r}"),
            );
        }
    }

    let ctl = &c.controller;
    each_drawn("controller.mbar", &ctl.mbar, positive)?;
    each_drawn("controller.kd", &ctl.kd, non_negative)?;
    each_drawn("controller.k1", &ctl.k1, non_negative)?;
    each_drawn("controller.k2", &ctl.k2, non_negative)?;
    positive("controller.alpha", ctl.alpha)?;
    param("controller.phi", &ctl.phi, positive)?;
    non_negative("controller.oracle_delay", ctl.oracle_delay)?;
    if ctl.oracle_delay > MAX_EPISODE {
        return fail("controller.oracle_delay", format!("must be at most {MAX_EPISODE} s, got {}", ctl.oracle_delay));
    }
    if let Some(l) = &ctl.torque_limit {
        each("controller.torque_limit", l, positive)?;
    }

    if c.residual.window == 0 {
        return fail("residual.window", "must be at least 1 step".into());
    }
    let d = &c.detector;
    if d.h == 0 {
        return fail("detector.h", "must be at least 1 (h = 0 would alarm on no evidence)".into());
    }
    positive("detector.lambda", d.lambda.value())?;
    non_negative("detector.cusum_drift", d.cusum_drift)?;
    positive("detector.cusum_threshold", d.cusum_threshold)?;

    let f = &c.fault;
    let joints = match &f.joints {
        Joints::List(j) => j,
        Joints::OneOf { one_of } => one_of,
    };
    if joints.is_empty() {
        return fail("fault.joints", "names no joint".into());
    }
    if let Some(j) = joints.iter().find(|j| !(1..=3).contains(*j)) {
        return fail("fault.joints", format!("joint {j} does not exist: joints are 1, 2 and 3"));
    }
    let mut sorted = joints.clone();
    sorted.sort();
    sorted.dedup();
    if sorted.len() != joints.len() {
        return fail("fault.joints", "lists a joint twice".into());
    }
    match f.kind {
        FaultKind::None | FaultKind::Stuck | FaultKind::Bias | FaultKind::Drift => {
            f.magnitude.check("fault.magnitude", |_| Ok(()))?
        }
        FaultKind::Noise => f.magnitude.check("fault.magnitude", |v| {
            if v >= 0.0 { Ok(()) } else { Err(format!("a noise fault's σ_f must be zero or positive, got {v}")) }
        })?,
        FaultKind::LossOfEffectiveness => f.magnitude.check("fault.magnitude", |v| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(format!("a loss of effectiveness γ must lie in [0, 1], got {v}"))
            }
        })?,
    }
    if let Some(onset) = &f.onset {
        let episode = s.episode;
        onset.check("fault.onset", |v| {
            if (0.0..episode).contains(&v) {
                Ok(())
            } else {
                Err(format!("must lie in [0, {episode}) s, the episode, got {v}"))
            }
        })?;
    }
    Ok(())
}
