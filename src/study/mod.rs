//! Study files (TOML) and their expansion into a flat list of instances.
//!
//! A study is a base configuration, optional named `[[case]]`s that override
//! parts of it, and an optional `[sweep]` whose every leaf is a list of values:
//! the cells are every case crossed with every combination of the sweep, and
//! each cell runs `replicates` instances. The backends never see TOML: they
//! get [`Instance`]s and a [`Context`].
//!
//! Here: [`Study`] and [`Cell`], and `Study::parse`, which runs the stages
//! kept in the submodules: `schema` (every section with its defaults, and
//! the drawable [`Param`]), `expand` (cases and sweeps), `carried` (a λ from
//! a calibration file), `validate` (each cell's fields), `resolve`
//! (references, nets read once each, σ̂_r) with `nets` (the nets a study
//! names, and where a cell's arm or clock is not its net's) and `at_noise`
//! (σ̂_r measured per cell); then `draws` (each instance from its index).
//! `templates` serves `scara-mc new`.

use std::path::{Path, PathBuf};

use toml::Value;

use crate::Real;
use crate::error::{FieldError, InputError, plain};
use crate::model::controller::Gains;
use crate::model::detector::{DetectorParams, Rule};
use crate::model::evaluate::Target;
use crate::model::faults::{FaultKind, FaultParams, first_step_at};
use crate::model::instance::{Context, Generator, Instance};
use crate::model::mlp::{ClassifierWeights, PredictorWeights, parse_weights};
use crate::model::plant::PlantParams;
use crate::model::rng;
use crate::model::trajectory::{Reference, TaskPath};

pub use crate::model::CONTROL_PERIOD;

mod at_noise;
mod carried;
mod draws;
pub use draws::{DRAWABLE, Drawable};
mod expand;
mod nets;
pub mod questions;
mod resolve;
mod schema;
pub mod templates;
mod training_file;
pub use training_file::load_training_file;
mod tuning;
pub use tuning::tuning_text;
mod validate;

pub use at_noise::{SigmaR, VALIDATION_RUNS, VALIDATION_SEED_XOR};
pub use carried::LambdaSpec;
pub use nets::{BUILTIN_ABSOLUTE, BUILTIN_CLASSIFIER, BUILTIN_INCREMENT};
use nets::{load_classifier, load_predictor};
use schema::*;
pub use schema::{JointParam, Joints, Param, PerJoint, Rows, Start};
use validate::{Check, validate};
pub(crate) use validate::{check_clock, check_fixed_arm};

/// The longest episode a study may ask for, s.
pub const MAX_EPISODE: Real = 3600.0;

/// The most control steps an episode may have (an hour at the default
/// clock: the reference tables of one path then take about 40 MB).
pub const MAX_STEPS: Real = 360_000.0;

/// The control periods a study may ask for, s (1 ms to 100 ms about the
/// paper's 10 ms, and down to 0.1 ms).
pub const CONTROL_PERIOD_RANGE: std::ops::RangeInclusive<Real> = 1e-4..=0.1;

/// The most cells a study may have (cases × sweep combinations).
pub const MAX_CELLS: u64 = 1_000_000;

/// A refused study file: which file, which cell, which field and why (the
/// crate's one input-error type).
pub type StudyError = InputError;

/// One grid cell: its label and its resolved configuration.
#[derive(Clone, Debug)]
pub struct Cell {
    pub case: String,
    /// (swept field path, value) in the sweep's order.
    pub swept: Vec<(String, Value)>,
    config: CellConfig,
    trajectory: u32,
    predictor: u32,
    classifier: Option<u32>,
    /// σ̂_r of this cell's predictor as its generator feeds it.
    sigma_r: [Real; 6],
}

/// A study ready to run.
#[derive(Clone, Debug)]
pub struct Study {
    pub name: String,
    /// Cells whose arm or clock is not their net's: (cell label, why).
    pub warnings: Vec<(String, String)>,
    /// Cells whose M̄ leaves the range that keeps the time-delay estimate
    /// stable on their nominal arm: (cell label, why, with the range).
    pub mbar_warnings: Vec<(String, String)>,
    pub path: PathBuf,
    /// The study file's text exactly as parsed: what a run hashes into its
    /// manifest and copies into its folder, never a second read of the file.
    pub source: std::sync::Arc<str>,
    pub seed: u64,
    pub replicates: u32,
    /// R of the random-number key `cell · R + replicate` without common
    /// random numbers: `replicates`, also in a round of fewer
    /// ([`Study::round`]), so a round's runs are the full study's first ones.
    pub key_stride: u32,
    /// The replicates per cell at the end of each block of the instance
    /// order before the last, which ends at `replicates`: none (one block,
    /// every cell's replicates in turn) but in a round past the first of a
    /// `when_answered` run, whose instances are its rounds' in turn, each
    /// round's new replicates cell by cell (docs/MODEL.md §9.6), so that a
    /// round is the next one's first instances ([`Study::instance`]).
    pub earlier_rounds: Vec<u32>,
    /// When a run ends.
    pub stop: Stop,
    /// Replicates traced per cell (the first ones).
    pub trace: u32,
    /// D of `alarm_within_deadline`, s.
    pub deadline: Real,
    /// `[evaluate] alarms` (default true): alarms.parquet is written.
    pub write_alarms: bool,
    /// `[output] runs` (default every row): which rows runs.parquet keeps.
    /// Short of every row, no alarms.parquet is written either, and each
    /// chunk's runs part holds its cells' summary states instead
    /// (docs/MODEL.md §10.4); a sample is at most `replicates`.
    pub rows: Rows,
    /// `[evaluate] targets` (default 1, 10 and 100 false alarms per hour):
    /// what `run` calibrates λ*(h) for; empty without `[evaluate]`.
    pub targets: Vec<Target>,
    pub episode: Real,
    pub t_arm: Real,
    pub cells: Vec<Cell>,
    /// The swept field paths, the columns that tell cells apart.
    pub sweep_keys: Vec<String>,
    /// `[[question]]` as written (see [`Study::questions`]).
    pub asked: Vec<questions::Question>,
    pub context: Context,
    /// Whether some cell's σ̂_r is still to be measured by
    /// [`Study::measure_sigma_r`] (a parallel generator, or `at_noise`):
    /// such a study draws no instance until it is.
    pub sigma_r_pending: bool,
}

/// When a run of a study ends (`[study] stop`, docs/MODEL.md §9.6).
#[derive(Clone, Debug, PartialEq)]
pub enum Stop {
    /// After `replicates` per cell (the default).
    AtReplicates,
    /// At the first of these rounds (replicates per cell, ascending, the
    /// last `replicates`) at which every question's decisions are settled.
    WhenAnswered { rounds: Vec<u32> },
}

/// The rounds of a `when_answered` study: `check_every`'s list, or its first
/// round doubled (default 1000), each below `replicates`, then `replicates`.
fn stop_rounds(s: &schema::StudySection) -> Result<Stop, FieldError> {
    let field = |why: String| FieldError::new("study.check_every", why);
    if s.stop == schema::StopRule::AtReplicates {
        if s.check_every.is_some() {
            return Err(field(
                "sets the rounds of stop = \"when_answered\"; this study stops at its replicates".into(),
            ));
        }
        return Ok(Stop::AtReplicates);
    }
    let mut rounds: Vec<u32> = match s.check_every.clone().unwrap_or(schema::CheckEvery::First(1000)) {
        schema::CheckEvery::First(0) => return Err(field("a first round of 0 replicates".into())),
        schema::CheckEvery::First(n) => {
            std::iter::successors(Some(n), |&b| b.checked_mul(2)).take_while(|&b| b < s.replicates).collect()
        }
        schema::CheckEvery::Rounds(v) => {
            if v.first() == Some(&0) || v.windows(2).any(|w| w[0] >= w[1]) {
                return Err(field(format!("{v:?}: rounds of replicates rise from at least 1")));
            }
            if v.last().is_some_and(|&b| b > s.replicates) {
                return Err(field(format!("{v:?}: a round beyond the {} replicates", s.replicates)));
            }
            v.into_iter().filter(|&b| b < s.replicates).collect()
        }
    };
    rounds.push(s.replicates);
    Ok(Stop::WhenAnswered { rounds })
}

/// A short text for a swept value: strings bare, the rest as TOML writes them.
/// A draw reads as `U(a, b)`, `logU(a, b)` or `one of [..]`, also inside a
/// list, so a swept arm stays readable in tables and messages.
pub fn value_label(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Float(x) => number_label(*x),
        Value::Array(items) if items.iter().any(|x| x.is_float()) => {
            format!("[{}]", items.iter().map(value_label).collect::<Vec<_>>().join(", "))
        }
        Value::Table(t) => draw_label(t).unwrap_or_else(|| v.to_string()),
        Value::Array(items) if items.iter().any(Value::is_table) => {
            format!("[{}]", items.iter().map(value_label).collect::<Vec<_>>().join(", "))
        }
        other => other.to_string(),
    }
}

/// A number as tables and messages print it: the shortest text that reads
/// back to it, in scientific notation below 10⁻³ and from 10⁶ (σ reads
/// 1e-6 everywhere), whole numbers without a fraction (18, not 18.0).
pub fn number_label(x: f64) -> String {
    if x != 0.0 && x.is_finite() && (x.abs() < 1e-3 || x.abs() >= 1e6) { format!("{x:e}") } else { format!("{x}") }
}

/// `x` to `digits` significant digits (a midpoint, a range read off a
/// bisection, a value a person writes into a study).
pub fn round_significant(x: Real, digits: i32) -> Real {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let scale = 10f64.powi(digits - 1 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

/// A per-joint value as a study writes it: one number where the three
/// joints agree, else the list (`0.03`, `[0.1, 0.1, 0.05]`).
pub fn per_joint_label(v: [Real; 3]) -> String {
    if v[0] == v[1] && v[1] == v[2] { number_label(v[0]) } else { format!("[{}]", v.map(number_label).join(", ")) }
}

/// `{ uniform = [a, b] }` as `U(a, b)`, and so on; None for any other table.
fn draw_label(t: &toml::Table) -> Option<String> {
    let (key, Value::Array(xs)) = t.iter().next().filter(|_| t.len() == 1)? else { return None };
    let list = xs.iter().map(value_label).collect::<Vec<_>>().join(", ");
    match (key.as_str(), xs.len()) {
        ("uniform", 2) => Some(format!("U({list})")),
        ("log_uniform", 2) => Some(format!("logU({list})")),
        ("one_of", _) => Some(format!("one of [{list}]")),
        _ => None,
    }
}

impl Study {
    /// Reads, validates and expands a study file. Nothing runs on a bad file.
    pub fn load(path: &Path) -> Result<Study, StudyError> {
        let file = path.display().to_string();
        let text = crate::io::read_input_text(path, crate::io::MAX_STUDY_BYTES)
            .map_err(|e| InputError::unreadable(&file, &e))?;
        let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let default_name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        Study::from_text(&text, &file, &base_dir, &default_name)
    }

    /// As [`Study::load`], from text; `file` names it in errors and
    /// `base_dir` anchors relative paths: [`Study::parse`], then
    /// [`Study::measure_sigma_r`].
    pub fn from_text(text: &str, file: &str, base_dir: &Path, default_name: &str) -> Result<Study, StudyError> {
        Study::parse(text, file, base_dir, default_name)?.measure_sigma_r()
    }

    /// The study a text describes, its σ̂_r still the nets' own: the file's
    /// cases and sweep expanded into cell configurations (`expand`), each
    /// validated (`validate`), then resolved: references and nets
    /// (`resolve`, which reads the weights and calibration files a study
    /// names). Nothing is simulated here; [`Study::measure_sigma_r`] does
    /// that where a cell needs it.
    pub fn parse(text: &str, file: &str, base_dir: &Path, default_name: &str) -> Result<Study, StudyError> {
        let err = |cell: &str, field: &str, reason: String| FieldError::new(field, reason).in_file(file, cell);
        let expanded = expand::read(text, file)?;
        let mut calibrations: Vec<carried::CalibrationFile> = Vec::new();
        let mut resolver = resolve::Resolver::new(base_dir);
        let mut cells = Vec::with_capacity(expanded.cell_count());
        for (case, combo, label, v) in expanded.cells() {
            let mut config: CellConfig = serde_path_to_error::deserialize(v).map_err(|e| {
                let field = e.path().to_string();
                err(&label, &field, plain(&e.into_inner().to_string()))
            })?;
            carried::carry_lambda(&mut config, base_dir, &mut calibrations).map_err(|e| e.in_file(file, &label))?;
            validate(&config).map_err(|e| e.in_file(file, &label))?;
            let cell = resolver.cell(case, combo, config).map_err(|e| e.in_file(file, &label))?;
            cells.push(cell);
        }
        let sweep_keys = expanded.sweep_keys;
        let evaluate = expanded.evaluate;
        let asked = expanded.questions;
        let rows = match expanded.output.rows().map_err(|e| e.in_file(file, ""))? {
            Rows::Sample(n) => Rows::Sample(n.min(cells[0].config.study.replicates)),
            r => r,
        };
        let write_runs = rows == Rows::All;
        let first = &cells[0].config.study;
        // Study-wide settings must not differ between cells.
        for c in &cells {
            let s = &c.config.study;
            if s.seed != first.seed
                || s.replicates != first.replicates
                || s.episode != first.episode
                || s.control_period != first.control_period
                || s.substeps != first.substeps
                || s.trace != first.trace
                || s.common_random_numbers != first.common_random_numbers
                || s.deadline != first.deadline
                || s.stop != first.stop
                || s.check_every != first.check_every
            {
                return Err(err(
                    "",
                    "study",
                    "seed, replicates, episode, control_period, substeps, trace, common_random_numbers, deadline, stop and check_every are study-wide: cases and sweeps may not change them".into(),
                ));
            }
        }
        if let Some(name) = &first.name {
            expand::check_label("study.name", name).map_err(|e| e.in_file(file, ""))?;
        }
        if first.trace > first.replicates {
            return Err(err(
                "",
                "study.trace",
                format!("traces {} replicates per cell, but a cell has only {}", first.trace, first.replicates),
            ));
        }
        let total = cells.len() as u64 * first.replicates as u64;
        if total > u32::MAX as u64 {
            return Err(err("", "study.replicates", format!("{total} instances exceed the limit of {}", u32::MAX)));
        }
        if !write_runs && evaluate.as_ref().is_some_and(|e| e.alarms == Some(true)) {
            return Err(err(
                "",
                "evaluate.alarms",
                "alarms.parquet holds a row per instance and setting, and [output] runs = false or { sample = N } keeps no alarm rows: drop `alarms = true`, or set runs = true".into(),
            ));
        }
        let evaluate_section_alarms = write_runs && evaluate.as_ref().is_some_and(|e| e.alarms.unwrap_or(true));
        let targets = match evaluate.as_ref().map(|e| e.targets.as_ref()) {
            None => Vec::new(),
            Some(None) => Target::DEFAULT.to_vec(),
            Some(Some(t)) => t.targets().map_err(|e| e.in_file(file, ""))?,
        };
        let evaluate = match &evaluate {
            Some(e) => Some(e.grid(&cells).map_err(|e| e.in_file(file, ""))?),
            None => None,
        };
        let context = resolver.context(first, evaluate);
        let stop = stop_rounds(first).map_err(|e| e.in_file(file, ""))?;
        let mut study = Study {
            name: first.name.clone().unwrap_or_else(|| default_name.to_string()),
            warnings: Vec::new(),
            mbar_warnings: Vec::new(),
            path: PathBuf::from(file),
            source: std::sync::Arc::from(text),
            seed: first.seed,
            replicates: first.replicates,
            key_stride: first.replicates,
            earlier_rounds: Vec::new(),
            stop,
            trace: first.trace,
            deadline: first.deadline,
            write_alarms: evaluate_section_alarms,
            rows,
            targets,
            episode: first.episode,
            t_arm: first.t_arm,
            cells,
            sweep_keys,
            asked,
            context,
            sigma_r_pending: false,
        };
        study.check_stop().map_err(|e| e.in_file(file, ""))?;
        study.check_rows().map_err(|e| e.in_file(file, ""))?;
        study.sigma_r_pending = study.cells.iter().any(Cell::measures_sigma_r);
        study.warnings = study.net_mismatches();
        study.mbar_warnings = study.mbar_out_of_range();
        Ok(study)
    }

    /// The parsed study with every cell's σ̂_r as its generator feeds its
    /// net (`resolve::resolve_sigma_r`): recalibrated for a parallel
    /// generator and measured at the cell's noise for `at_noise`, each on
    /// simulated fault-free runs (docs/MODEL.md §6.4). A study that needs
    /// neither is returned as it is.
    pub fn measure_sigma_r(mut self) -> Result<Study, StudyError> {
        if !self.sigma_r_pending {
            return Ok(self);
        }
        self.resolve_sigma_r().map_err(|(i, field, e)| {
            let label = self.cells[i].label();
            FieldError::new(field, e).in_file(self.path.display().to_string(), format!("{label}: "))
        })?;
        self.sigma_r_pending = false;
        Ok(self)
    }

    /// The distinct `[detector]` settings of the cells, in the order met:
    /// what the summary's detection columns describe.
    pub fn own_settings(&self) -> Vec<String> {
        let mut seen = std::collections::HashSet::new();
        self.cells.iter().map(Cell::setting).filter(|s| seen.insert(s.clone())).collect()
    }

    /// What `run` answers: the study's `[[question]]`s, or, where it asks
    /// none and has `[evaluate]`, λ*(h) per group for its targets.
    pub fn questions(&self) -> Vec<questions::Question> {
        match (self.asked.is_empty(), self.targets.is_empty()) {
            (false, _) => self.asked.clone(),
            (true, false) => vec![questions::default_for(&self.targets)],
            (true, true) => Vec::new(),
        }
    }

    /// The questions of a study's text ([`Study::questions`]) without
    /// building its cells or nets: what `scara-mc answer` asks of a
    /// finished folder's data.
    pub fn questions_in(text: &str, file: &str) -> Result<Vec<questions::Question>, StudyError> {
        let expanded = expand::read(text, file)?;
        if !expanded.questions.is_empty() {
            return Ok(expanded.questions);
        }
        Ok(match expanded.evaluate.as_ref().map(|e| e.targets.as_ref()) {
            None => Vec::new(),
            Some(None) => vec![questions::default_for(&Target::DEFAULT)],
            Some(Some(t)) => vec![questions::default_for(&t.targets().map_err(|e| e.in_file(file, ""))?)],
        })
    }

    /// The SHA-256 of the study's text as parsed ([`Study::source`]).
    pub fn sha256(&self) -> String {
        crate::checksum::sha256(self.source.as_bytes())
    }

    /// The study cut to its first `replicates` per cell (a round of a
    /// `when_answered` run): each run meets the draws it meets in the full
    /// study (the key stride stays), traces at most that many. Its
    /// instances come in blocks, one per round of the study's up to this
    /// one ([`Study::round_ends`]), so the rounds before it are its first
    /// instances and a run of it continues theirs.
    pub fn round(&self, replicates: u32) -> Study {
        assert!(replicates >= 1 && replicates <= self.replicates, "a round within the study's replicates");
        let rows = match self.rows {
            Rows::Sample(n) => Rows::Sample(n.min(replicates)),
            r => r,
        };
        let earlier: &[u32] = match &self.stop {
            Stop::WhenAnswered { rounds } => rounds,
            Stop::AtReplicates => &[],
        };
        let earlier_rounds = earlier.iter().copied().filter(|&b| b < replicates).collect();
        Study { replicates, earlier_rounds, trace: self.trace.min(replicates), rows, ..self.clone() }
    }

    /// The replicates per cell at the end of each block of the instance
    /// order ([`Study::earlier_rounds`], then `replicates`).
    pub fn round_ends(&self) -> impl Iterator<Item = u32> + '_ {
        self.earlier_rounds.iter().copied().chain([self.replicates])
    }

    /// The replicates of each block of the instance order, in turn
    /// (b_{j−1}..b_j of [`Study::round_ends`], from 0).
    pub fn round_blocks(&self) -> impl Iterator<Item = std::ops::Range<u32>> + '_ {
        let starts = std::iter::once(0).chain(self.earlier_rounds.iter().copied());
        starts.zip(self.round_ends()).map(|(a, b)| a..b)
    }

    /// The instances at the end of each block of the instance order
    /// ([`Study::round_ends`] × cells).
    pub fn instance_blocks(&self) -> Vec<u64> {
        self.round_ends().map(|b| b as u64 * self.cells.len() as u64).collect()
    }

    /// Whether a cell's runs come in more than one stretch of the
    /// instance order (a round after the first): the tables then hold
    /// every cell open to the end.
    pub fn cells_recur(&self) -> bool {
        !self.earlier_rounds.is_empty()
    }

    /// Whether runs.parquet keeps every row (`[output] runs = true`).
    pub fn write_runs(&self) -> bool {
        self.rows == Rows::All
    }

    /// N of `[output] runs = { sample = N }`.
    pub fn sample_runs(&self) -> Option<u32> {
        match self.rows {
            Rows::Sample(n) => Some(n),
            _ => None,
        }
    }

    /// Refuses `[output] runs = false` where a question pairs runs (a
    /// compare question reads them from runs.parquet).
    fn check_rows(&self) -> Result<(), FieldError> {
        match self.asked.iter().find(|q| matches!(q.ask, questions::Ask::Compare { .. })) {
            Some(q) if !self.write_runs() => Err(FieldError::new(
                "output.runs",
                format!(
                    "question {:?} compares runs paired by their random numbers, which it reads from runs.parquet, and runs = {} keeps {}: set runs = true",
                    q.name,
                    if self.sample_runs().is_some() { "{ sample = N }" } else { "false" },
                    if self.sample_runs().is_some() {
                        "only a sample, on which the answer would not be the study's"
                    } else {
                        "none"
                    }
                ),
            )),
            _ => Ok(()),
        }
    }

    /// Refuses a `when_answered` study whose questions have nothing to settle.
    fn check_stop(&self) -> Result<(), FieldError> {
        if self.stop == Stop::AtReplicates {
            return Ok(());
        }
        let why = |w: &str| Err(FieldError::new("study.stop", w));
        let questions = self.questions();
        if questions.is_empty() {
            return why(
                "\"when_answered\" stops once the study's questions are settled, but it asks none: add [[question]] or [evaluate]",
            );
        }
        if questions.iter().any(|q| matches!(&q.ask, questions::Ask::Calibrate { on, .. } if !on.is_empty())) {
            return why(
                "a calibrate question read on a reference group (`on`) is not decided on confidence sequences yet, so it cannot stop a run: drop `on`, or stop = \"at_replicates\"",
            );
        }
        Ok(())
    }

    pub fn instance_count(&self) -> usize {
        self.cells.len() * self.replicates as usize
    }

    /// The first cell's arm as `[plant]` sets it (no payload, friction or
    /// disturbance): what `dynamics --study` evaluates.
    pub fn arm(&self) -> PlantParams {
        self.cells[0].config.plant.arm()
    }

    /// Human-readable label of a cell: its case and swept values.
    pub fn cell_label(&self, cell: usize) -> String {
        self.cells[cell].label()
    }
}

impl Cell {
    /// σ̂_r of this cell's predictor as its generator feeds it (the net's
    /// own until [`Study::measure_sigma_r`] where that measures it).
    pub fn sigma_r(&self) -> [Real; 6] {
        self.sigma_r
    }

    /// Whether the cell's σ̂_r is measured on simulated runs
    /// ([`Study::measure_sigma_r`]) rather than read off its net.
    fn measures_sigma_r(&self) -> bool {
        self.config.residual.generator == Generator::Parallel || self.config.residual.sigma_r == SigmaR::AtNoise
    }

    /// The cell's case and swept values, as error messages name it.
    fn label(&self) -> String {
        let mut parts = vec![self.case.clone()];
        parts.extend(self.swept.iter().map(|(k, v)| format!("{k}={}", value_label(v))));
        parts.join(" ")
    }

    /// The cell's decision rule.
    pub fn rule(&self) -> Rule {
        self.config.detector.rule
    }

    /// The cell's own `[detector]` setting in words ("threshold, h = 3, λ = 5").
    pub fn setting(&self) -> String {
        let d = &self.config.detector;
        match d.rule {
            Rule::Threshold => format!("threshold, h = {}, λ = {}", d.h, d.lambda.value()),
            Rule::Classifier => format!("classifier, h = {}", d.h),
            Rule::Cusum => format!("cusum, ν = {}, H = {}", d.cusum_drift, d.cusum_threshold),
        }
    }

    pub fn rule_name(&self) -> &'static str {
        match self.config.detector.rule {
            Rule::Threshold => "threshold",
            Rule::Classifier => "classifier",
            Rule::Cusum => "cusum",
        }
    }
}
