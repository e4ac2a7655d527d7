//! The study file's schema: every section with its defaults (each the
//! model's own default, so the paper's arm, path, gains and detector are
//! written once), and the per-instance [`Param`] and [`JointParam`] a field
//! may be drawn from.

use serde::{Deserialize, Serialize};

use super::validate::Check;
use super::{CONTROL_PERIOD, Cell, LambdaSpec, SigmaR};
use crate::Real;
use crate::error::{FieldError, as_in_file};
use crate::model::controller::{Gains, Law, SwitchRule};
use crate::model::detector::{DetectorParams, Rule};
use crate::model::evaluate::{EvalGrid, Target};
use crate::model::faults::FaultKind;
use crate::model::instance::Generator;
use crate::model::plant::PlantParams;
use crate::model::trajectory::{Sphere, TaskPath, Waypoints};
/// A number that is fixed or drawn per instance (docs/MODEL.md §9.5).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(
    untagged,
    expecting = "a number, { uniform = [lo, hi] }, { log_uniform = [lo, hi] } or { one_of = [v1, v2, ...] }"
)]
pub enum Param {
    Fixed(Real),
    Uniform { uniform: [Real; 2] },
    LogUniform { log_uniform: [Real; 2] },
    OneOf { one_of: Vec<Real> },
}

impl Param {
    /// The value for the setup uniform `u`, which is asked for only when the
    /// value is drawn (a fixed one draws nothing).
    pub(super) fn draw(&self, u: impl FnOnce() -> Real) -> Real {
        match self {
            Param::Fixed(v) => *v,
            Param::Uniform { uniform: [a, b] } => a + (b - a) * u(),
            Param::LogUniform { log_uniform: [a, b] } => (a.ln() + (b.ln() - a.ln()) * u()).exp(),
            Param::OneOf { one_of } => one_of[((u() * one_of.len() as Real) as usize).min(one_of.len() - 1)],
        }
    }

    pub(super) fn is_drawn(&self) -> bool {
        !matches!(self, Param::Fixed(_))
    }

    /// The smallest and largest value a draw can give.
    pub(super) fn range(&self) -> [Real; 2] {
        match self {
            Param::Fixed(v) => [*v, *v],
            Param::Uniform { uniform } => *uniform,
            Param::LogUniform { log_uniform } => *log_uniform,
            Param::OneOf { one_of } => {
                one_of.iter().fold([Real::INFINITY, Real::NEG_INFINITY], |[lo, hi], &v| [lo.min(v), hi.max(v)])
            }
        }
    }

    /// The value the controller's model and the reference take for a drawn
    /// field: the fixed value; the midpoint of a uniform range or of a
    /// one_of list's extremes; the geometric midpoint of a log-uniform range.
    pub(super) fn nominal(&self) -> Real {
        let [a, b] = self.range();
        // A midpoint is rounded to 12 significant digits: √(0.2 · 0.45) is
        // 0.3, not 0.30000000000000004 (which no arm table should carry).
        let round = |x: Real| super::round_significant(x, 12);
        match self {
            Param::Fixed(v) => *v,
            Param::LogUniform { .. } => round((a * b).sqrt()),
            Param::Uniform { .. } | Param::OneOf { .. } => round(0.5 * (a + b)),
        }
    }

    pub(super) fn check(&self, field: &str, ok: impl Fn(Real) -> Result<(), String>) -> Check {
        let fail = |reason: String| FieldError::new(field, reason);
        if let Param::OneOf { one_of } = self {
            if one_of.is_empty() {
                return Err(fail("one_of lists no value".into()));
            }
            if one_of.iter().any(|v| !v.is_finite()) {
                return Err(fail("must be finite".into()));
            }
            return one_of.iter().try_for_each(|&v| ok(v)).map_err(fail);
        }
        let [a, b] = self.range();
        if !a.is_finite() || !b.is_finite() {
            return Err(fail("must be finite".into()));
        }
        if a > b {
            return Err(fail(format!("the range [{a}, {b}] is empty (lo > hi)")));
        }
        if let Param::LogUniform { .. } = self
            && a <= 0.0
        {
            return Err(fail(format!("a log-uniform range must be positive, got lo = {a}")));
        }
        ok(a).and_then(|_| ok(b)).map_err(fail)
    }
}

/// A per-joint value that may be drawn: one [`Param`] for every joint (each
/// joint drawn on its own channel), or three.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(
    untagged,
    expecting = "a number, a list of three, or a draw such as { uniform = [lo, hi] } (alone or as list elements)"
)]
pub enum JointParam {
    All(Param),
    Each([Param; 3]),
}

impl JointParam {
    pub fn fixed(v: [Real; 3]) -> JointParam {
        JointParam::Each(v.map(Param::Fixed))
    }

    /// Joint j's (0-based) parameter.
    pub(super) fn joint(&self, j: usize) -> &Param {
        match self {
            JointParam::All(p) => p,
            JointParam::Each(ps) => &ps[j],
        }
    }

    /// Each joint's nominal value ([`Param::nominal`]).
    pub(super) fn nominal(&self) -> [Real; 3] {
        std::array::from_fn(|j| self.joint(j).nominal())
    }
}

/// The faulty joints, fixed or one drawn per instance.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(untagged, expecting = "a list of joints such as [1, 2], or { one_of = [1, 2, 3] }")]
pub enum Joints {
    List(Vec<u32>),
    OneOf { one_of: Vec<u32> },
}

/// A per-joint value: one number for all three joints, or three.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
#[serde(untagged, expecting = "a number or a list of three numbers")]
pub enum PerJoint {
    All(Real),
    Each([Real; 3]),
}

impl PerJoint {
    pub fn get(&self) -> [Real; 3] {
        match *self {
            PerJoint::All(v) => [v; 3],
            PerJoint::Each(v) => v,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Start {
    OnReference,
    Rest,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(super) struct StudySection {
    #[serde(default)]
    pub(super) name: Option<String>,
    pub(super) seed: u64,
    #[serde(default = "one")]
    pub(super) replicates: u32,
    #[serde(default = "default_episode")]
    pub(super) episode: Real,
    /// t_s, s: the control period; every time rule is on its grid.
    #[serde(default = "default_control_period")]
    pub(super) control_period: Real,
    #[serde(default = "default_substeps")]
    pub(super) substeps: u32,
    #[serde(default = "default_t_arm")]
    pub(super) t_arm: Real,
    /// Trace the first `trace` replicates of every cell (traces.parquet).
    #[serde(default)]
    pub(super) trace: u32,
    /// Key every draw and noise sample by the replicate (true, the default:
    /// replicate r meets the same plant, fault and noise in every cell, so
    /// cells are paired) or by the global instance index (false:
    /// independent cells).
    #[serde(default = "yes")]
    pub(super) common_random_numbers: bool,
    /// D, s: an alarm within [t_f, t_f + D] counts toward
    /// `alarm_within_deadline` (detection in time, or its fault-free baseline).
    #[serde(default = "default_deadline")]
    pub(super) deadline: Real,
    /// When a run ends: after `replicates` (the default), or at the first
    /// round at which every question's decisions are settled.
    #[serde(default)]
    pub(super) stop: StopRule,
    /// The rounds of `stop = "when_answered"`: the first round's replicates,
    /// doubled at each round after (default 1000), or the rounds listed.
    #[serde(default)]
    pub(super) check_every: Option<CheckEvery>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopRule {
    #[default]
    AtReplicates,
    WhenAnswered,
}

#[derive(Clone, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(untagged)]
pub enum CheckEvery {
    First(u32),
    Rounds(Vec<u32>),
}

fn default_deadline() -> Real {
    1.0
}

fn yes() -> bool {
    true
}

fn one() -> u32 {
    1
}
fn default_episode() -> Real {
    10.0
}
fn default_control_period() -> Real {
    CONTROL_PERIOD
}
fn default_substeps() -> u32 {
    10
}
fn default_t_arm() -> Real {
    0.5
}

// Each section's defaults are its `Default` impl, built from the model's own
// defaults (the paper's arm, path, gains and detector): one definition each.

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub(super) struct TrajectorySection {
    /// "sphere" (the paper's) or "waypoints" (a pick-and-place cycle).
    pub(super) kind: PathKind,
    pub(super) radius: Real,
    pub(super) center: [Real; 3],
    pub(super) theta0: Real,
    pub(super) phi0: Real,
    pub(super) omega_theta: Real,
    pub(super) omega_phi: Real,
    /// The cycle's task-space waypoints [[x, y, z], ...], m.
    pub(super) waypoints: Vec<[Real; 3]>,
    /// Each move's time, s.
    pub(super) segment_time: Real,
    /// The hold at each waypoint, s.
    pub(super) dwell: Real,
    pub(super) start: Start,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PathKind {
    #[default]
    Sphere,
    Waypoints,
}

impl Default for TrajectorySection {
    fn default() -> Self {
        let s = Sphere::default();
        TrajectorySection {
            radius: s.radius,
            center: s.center,
            theta0: s.theta0,
            phi0: s.phi0,
            omega_theta: s.omega_theta,
            omega_phi: s.omega_phi,
            kind: PathKind::Sphere,
            waypoints: Vec::new(),
            segment_time: 1.0,
            dwell: 0.5,
            start: Start::OnReference,
        }
    }
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub(super) struct PlantSection {
    /// The arm (MODEL.md §1): a1, a2 (m); lc1, lc2 (m); m1, m2, m3 (kg);
    /// I1, I2, I3 (kg·m²); g (m/s²). The controller's nominal model is
    /// this arm (a drawn element at its nominal value); the payload stays
    /// unknown to it.
    pub(super) link_lengths: [Param; 2],
    pub(super) com_distances: [Param; 2],
    pub(super) masses: [Param; 3],
    pub(super) inertias: [Param; 3],
    pub(super) gravity: Param,
    pub(super) payload: Param,
    pub(super) friction: JointParam,
    pub(super) disturbance_offset: PerJoint,
    pub(super) disturbance_amplitude: PerJoint,
    pub(super) disturbance_freq: PerJoint,
}

impl Default for PlantSection {
    /// The paper's arm: no payload, friction or disturbance.
    fn default() -> Self {
        let p = PlantParams::default();
        PlantSection {
            link_lengths: [p.a1, p.a2].map(Param::Fixed),
            com_distances: [p.lc1, p.lc2].map(Param::Fixed),
            masses: [p.m1, p.m2, p.m3].map(Param::Fixed),
            inertias: [p.i1, p.i2, p.i3].map(Param::Fixed),
            gravity: Param::Fixed(p.gravity),
            payload: Param::Fixed(p.payload),
            friction: JointParam::fixed(p.friction),
            disturbance_offset: PerJoint::Each(p.dist_offset),
            disturbance_amplitude: PerJoint::Each(p.dist_amplitude),
            disturbance_freq: PerJoint::Each(p.dist_freq),
        }
    }
}

impl PlantSection {
    /// The cell's nominal arm (each drawn element at its [`Param::nominal`]),
    /// without payload, friction or disturbance: the controller's model and
    /// the arm the reference is solved on.
    pub(super) fn arm(&self) -> PlantParams {
        let n = |ps: &[Param]| ps.iter().map(Param::nominal).collect::<Vec<_>>();
        let (a, lc, m, i) = (n(&self.link_lengths), n(&self.com_distances), n(&self.masses), n(&self.inertias));
        PlantParams {
            a1: a[0],
            a2: a[1],
            lc1: lc[0],
            lc2: lc[1],
            m1: m[0],
            m2: m[1],
            m3: m[2],
            i1: i[0],
            i2: i[1],
            i3: i[2],
            gravity: self.gravity.nominal(),
            ..PlantParams::default()
        }
    }
}

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub(super) struct NoiseSection {
    /// σ per joint; the default is the paper's noise-free case.
    pub(super) sigma: JointParam,
    /// The encoder's count r per joint (rad, rad, m); 0: a continuous reading.
    pub(super) resolution: PerJoint,
}

impl Default for JointParam {
    fn default() -> Self {
        JointParam::All(Param::Fixed(0.0))
    }
}

impl Default for PerJoint {
    fn default() -> Self {
        PerJoint::All(0.0)
    }
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub(super) struct ControllerSection {
    pub(super) law: Law,
    pub(super) phi: Param,
    pub(super) mbar: JointParam,
    pub(super) kd: JointParam,
    pub(super) k1: JointParam,
    pub(super) k2: JointParam,
    pub(super) alpha: Real,
    pub(super) switching: SwitchRule,
    /// d of the `oracle` rule: it switches at the first step at or after t_f + d, s.
    pub(super) oracle_delay: Real,
    pub(super) torque_limit: Option<PerJoint>,
}

impl Default for ControllerSection {
    /// The paper's gains, switched by the detector, no torque limits.
    fn default() -> Self {
        let g = Gains::default();
        ControllerSection {
            law: g.law,
            phi: Param::Fixed(g.phi),
            mbar: JointParam::fixed(g.mbar),
            kd: JointParam::fixed(g.kd),
            k1: JointParam::fixed(g.k1),
            k2: JointParam::fixed(g.k2),
            alpha: g.alpha,
            switching: g.switching,
            oracle_delay: 0.0,
            torque_limit: None,
        }
    }
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub(super) struct ResidualSection {
    /// A weights file (relative to the study file), or `builtin:absolute` /
    /// `builtin:increment` for the shipped nets.
    pub(super) weights: String,
    pub(super) generator: Generator,
    /// The parallel generator's re-anchoring window W, steps.
    pub(super) window: u32,
    /// σ̂_r as the net gives it, or measured at the cell's noise.
    pub(super) sigma_r: SigmaR,
}

impl Default for ResidualSection {
    /// The paper's absolute-state net, series-parallel; W = 50 for `parallel`.
    fn default() -> Self {
        ResidualSection {
            weights: "builtin:absolute".into(),
            generator: Generator::default(),
            window: 50,
            sigma_r: SigmaR::default(),
        }
    }
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub(super) struct DetectorSection {
    pub(super) rule: Rule,
    pub(super) h: u32,
    pub(super) lambda: LambdaSpec,
    pub(super) cusum_drift: Real,
    pub(super) cusum_threshold: Real,
    pub(super) classifier: Option<String>,
}

impl Default for DetectorSection {
    fn default() -> Self {
        let d = DetectorParams::default();
        DetectorSection {
            rule: d.rule,
            h: d.h,
            lambda: LambdaSpec::Value(d.lambda),
            cusum_drift: d.cusum_drift,
            cusum_threshold: d.cusum_threshold,
            classifier: None,
        }
    }
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub(super) struct FaultSection {
    #[serde(rename = "type")]
    pub(super) kind: FaultKind,
    pub(super) joints: Joints,
    pub(super) magnitude: Param,
    pub(super) onset: Option<Param>,
}

impl Default for FaultSection {
    /// No fault; joint 1 when a type is given without joints.
    fn default() -> Self {
        FaultSection { kind: FaultKind::None, joints: Joints::List(vec![1]), magnitude: Param::Fixed(0.0), onset: None }
    }
}

/// A list of evaluated values: written out, or `{ from, to, step }`.
#[derive(Clone, Debug, Deserialize)]
#[serde(untagged, expecting = "a list of numbers or { from = a, to = b, step = s }")]
pub(super) enum Grid {
    List(Vec<Real>),
    Range { from: Real, to: Real, step: Real },
}

/// The most values one `[evaluate]` list may expand to.
const MAX_EVALUATED: usize = 10_000;

/// The most settings one instance evaluates (h × λ for the threshold rule):
/// each costs 8 bytes per instance in a chunk and a tally row per cell.
pub const MAX_SETTINGS: usize = 100_000;

/// The most (cell, setting) rows of detection.parquet: each holds its step
/// histograms in memory for the whole run.
pub const MAX_TALLY_ROWS: usize = 1_000_000;

impl Grid {
    /// The values, ascending and without repeats.
    pub(super) fn values(&self, field: &str) -> Result<Vec<Real>, FieldError> {
        let mut v = match *self {
            Grid::List(ref v) => v.clone(),
            Grid::Range { from, to, step } => {
                if !(from.is_finite() && to.is_finite() && step.is_finite() && step > 0.0 && to >= from) {
                    return Err(FieldError::new(
                        field,
                        format!(
                            "a range needs finite from ≤ to and step > 0, got from = {from}, to = {to}, step = {step}"
                        ),
                    ));
                }
                // The last value within rounding of `to` is kept.
                let n = ((to - from) / step + 1e-9).floor() as usize + 1;
                if n > MAX_EVALUATED {
                    return Err(FieldError::new(field, format!("expands to {n} values, more than {MAX_EVALUATED}")));
                }
                // Rounded to 1e-12 so 2.0 + 3 × 0.1 reads 2.3, not 2.3000000000000003.
                (0..n).map(|i| ((from + i as Real * step) * 1e12).round() / 1e12).collect()
            }
        };
        if v.is_empty() {
            return Err(FieldError::new(field, "lists no value"));
        }
        if v.len() > MAX_EVALUATED {
            return Err(FieldError::new(field, format!("lists {} values, more than {MAX_EVALUATED}", v.len())));
        }
        v.sort_by(|a, b| a.total_cmp(b));
        v.dedup();
        Ok(v)
    }
}

/// `[evaluate]`: detector settings every instance evaluates in one pass.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct EvaluateSection {
    pub(super) h: Option<Grid>,
    pub(super) lambda: Option<Grid>,
    pub(super) cusum_threshold: Option<Grid>,
    /// Whether alarms.parquet (a row per instance and setting) is written.
    pub(super) alarms: Option<bool>,
    /// The false-alarm targets `run` calibrates λ*(h) for.
    pub(super) targets: Option<TargetsSection>,
}

/// `[output]`: which per-instance rows a run keeps (study-wide).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct OutputSection {
    /// Which rows runs.parquet keeps: `true` (every instance, the
    /// default), `false` (none), or `{ sample = N }` (each cell's first N
    /// replicates); where it keeps fewer than all, a chunk's parts carry
    /// each cell's summary state ([`OutputSection::rows`]).
    pub(super) runs: Option<toml::Value>,
}

/// The rows a study keeps in runs.parquet (`[output] runs`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rows {
    All,
    None,
    /// Each cell's first N replicates.
    Sample(u32),
}

impl OutputSection {
    pub(super) fn rows(&self) -> Result<Rows, FieldError> {
        let bad = || FieldError::new("output.runs", "must be true, false or { sample = N } with N a whole number ≥ 1");
        match &self.runs {
            None | Some(toml::Value::Boolean(true)) => Ok(Rows::All),
            Some(toml::Value::Boolean(false)) => Ok(Rows::None),
            Some(toml::Value::Table(t)) if t.len() == 1 => match t.get("sample") {
                Some(toml::Value::Integer(n)) if *n >= 1 && *n <= u32::MAX as i64 => Ok(Rows::Sample(*n as u32)),
                _ => Err(bad()),
            },
            Some(_) => Err(bad()),
        }
    }
}

/// `[evaluate] targets = { fa_per_hour = [...] }` or `{ fap = [...] }`.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct TargetsSection {
    pub(super) fa_per_hour: Option<Vec<Real>>,
    pub(super) fap: Option<Vec<Real>>,
}

impl TargetsSection {
    pub(super) fn targets(&self) -> Result<Vec<Target>, FieldError> {
        let mut out: Vec<Target> = Vec::new();
        out.extend(self.fa_per_hour.iter().flatten().map(|&r| Target::PerHour(r)));
        out.extend(self.fap.iter().flatten().map(|&p| Target::PerEpisode(p)));
        if out.is_empty() {
            return Err(FieldError::new(
                "evaluate.targets",
                "lists no target: give fa_per_hour = [...] or fap = [...]",
            ));
        }
        for t in &out {
            t.check().map_err(|e| FieldError::new("evaluate.targets", e))?;
        }
        Ok(out)
    }
}

impl EvaluateSection {
    /// The grid, checked against the rules and switching of the study's cells.
    pub(super) fn grid(&self, cells: &[Cell]) -> Result<EvalGrid, FieldError> {
        let list = |g: &Option<Grid>, field: &str| g.as_ref().map(|g| g.values(field)).transpose();
        let h = list(&self.h, "evaluate.h")?.unwrap_or_default();
        if let Some(&bad) = h.iter().find(|&&x| !(x >= 1.0 && x.fract() == 0.0 && x <= 100_000.0)) {
            return Err(FieldError::new(
                "evaluate.h",
                format!("values are whole numbers of steps in 1..=100000, got {bad}"),
            ));
        }
        let lambda = list(&self.lambda, "evaluate.lambda")?.unwrap_or_default();
        let cusum_threshold = list(&self.cusum_threshold, "evaluate.cusum_threshold")?.unwrap_or_default();
        for (field, v) in [("evaluate.lambda", &lambda), ("evaluate.cusum_threshold", &cusum_threshold)] {
            if let Some(&bad) = v.iter().find(|&&x| !(x.is_finite() && x > 0.0)) {
                return Err(FieldError::new(field, format!("values must be positive, got {bad}")));
            }
        }
        for c in cells {
            let sw = c.config.controller.switching;
            if matches!(sw, SwitchRule::Detector | SwitchRule::Either) {
                return Err(FieldError::new(
                    "evaluate",
                    format!(
                        "cell {:?} switches on the detector (controller.switching = {}): its trajectory after the first alarm depends on the detector setting, so one pass cannot stand for separate runs; use switching \"never\", \"tracking\" or \"oracle\"",
                        c.label(),
                        as_in_file(&sw)
                    ),
                ));
            }
            let need: &[(&str, bool)] = match c.config.detector.rule {
                Rule::Threshold => &[("evaluate.h", !h.is_empty()), ("evaluate.lambda", !lambda.is_empty())],
                Rule::Classifier => &[("evaluate.h", !h.is_empty())],
                Rule::Cusum => &[("evaluate.cusum_threshold", !cusum_threshold.is_empty())],
            };
            if let Some((field, _)) = need.iter().find(|(_, has)| !has) {
                return Err(FieldError::new(
                    *field,
                    format!("cell {:?} uses the {} rule, which evaluates this list: give it", c.label(), c.rule_name()),
                ));
            }
        }
        let grid = EvalGrid { h: h.into_iter().map(|x| x as u32).collect(), lambda, cusum_threshold };
        check_size(&grid, cells)?;
        Ok(grid)
    }
}

/// Refuses a grid whose settings per instance or tally rows would exhaust
/// memory, before anything is built for it.
fn check_size(grid: &EvalGrid, cells: &[Cell]) -> Result<(), FieldError> {
    let mut rows = 0usize;
    for c in cells {
        let n = grid.len(c.config.detector.rule);
        if n > MAX_SETTINGS {
            return Err(FieldError::new(
                "evaluate",
                format!(
                    "cell {:?} ({} rule) would evaluate {n} settings per instance, more than {MAX_SETTINGS}: use fewer values (h × λ for the threshold rule)",
                    c.label(),
                    c.rule_name()
                ),
            ));
        }
        rows += n;
    }
    if rows > MAX_TALLY_ROWS {
        return Err(FieldError::new(
            "evaluate",
            format!(
                "{} cells × their settings make {rows} (cell, setting) rows, more than {MAX_TALLY_ROWS}: use fewer values or fewer cells",
                cells.len()
            ),
        ));
    }
    Ok(())
}

/// One cell's configuration, after its case and sweep values are merged in.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub(super) struct CellConfig {
    pub(super) study: StudySection,
    #[serde(default)]
    pub(super) trajectory: TrajectorySection,
    #[serde(default)]
    pub(super) plant: PlantSection,
    #[serde(default)]
    pub(super) noise: NoiseSection,
    #[serde(default)]
    pub(super) controller: ControllerSection,
    #[serde(default)]
    pub(super) residual: ResidualSection,
    #[serde(default)]
    pub(super) detector: DetectorSection,
    #[serde(default)]
    pub(super) fault: FaultSection,
}

impl TrajectorySection {
    pub(super) fn to_path(&self) -> TaskPath {
        match self.kind {
            PathKind::Sphere => TaskPath::Sphere(self.to_sphere()),
            PathKind::Waypoints => TaskPath::Waypoints(Waypoints {
                points: self.waypoints.clone(),
                segment_time: self.segment_time,
                dwell: self.dwell,
            }),
        }
    }

    fn to_sphere(&self) -> Sphere {
        Sphere {
            radius: self.radius,
            center: self.center,
            theta0: self.theta0,
            phi0: self.phi0,
            omega_theta: self.omega_theta,
            omega_phi: self.omega_phi,
        }
    }
}
