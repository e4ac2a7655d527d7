//! Resolution of a study's cells: the joint-space references and the nets
//! (each weights file read once per study), the only stage of
//! [`Study::parse`] that reads files other than the study; then, as a step
//! of its own ([`Study::measure_sigma_r`]), σ̂_r of a parallel generator or
//! at a cell's noise, the only one that simulates.

use super::*;
use crate::model::evaluate::EvalGrid;

/// The tables a study's cells point into, filled as cells are resolved.
pub(super) struct Resolver<'a> {
    base_dir: &'a Path,
    /// (path, nominal links, reference): one per distinct pair.
    references: Vec<(TaskPath, [Real; 2], Reference)>,
    predictors: Vec<(String, PredictorWeights)>,
    classifiers: Vec<(String, ClassifierWeights)>,
    /// Each weights spec as the study wrote it, and the net it names.
    predictor_specs: Vec<(String, u32)>,
    classifier_specs: Vec<(String, u32)>,
}

impl<'a> Resolver<'a> {
    pub(super) fn new(base_dir: &'a Path) -> Self {
        Resolver {
            base_dir,
            references: Vec::new(),
            predictors: Vec::new(),
            classifiers: Vec::new(),
            predictor_specs: Vec::new(),
            classifier_specs: Vec::new(),
        }
    }

    /// One validated cell with its reference and nets; σ̂_r is the
    /// predictor's own until [`Study::resolve_sigma_r`].
    pub(super) fn cell(
        &mut self,
        case: &str,
        combo: &[(String, Value)],
        config: CellConfig,
    ) -> Result<Cell, FieldError> {
        let trajectory = self.reference(&config)?;
        let predictor = self.predictor(&config.residual.weights)?;
        let classifier = match (&config.detector.rule, &config.detector.classifier) {
            (Rule::Classifier, Some(spec)) => Some(self.classifier(spec)?),
            (Rule::Classifier, None) => {
                return Err(FieldError::new(
                    "detector.classifier",
                    "the classifier rule needs a classifier weights file (or \"builtin:classifier\")",
                ));
            }
            _ => None,
        };
        Ok(Cell {
            case: case.to_string(),
            swept: combo.to_vec(),
            sigma_r: self.predictors[predictor as usize].1.sigma_r,
            config,
            trajectory,
            predictor,
            classifier,
        })
    }

    /// The joint-space reference: the path's inverse kinematics on the
    /// cell's nominal links, built once per (path, links).
    fn reference(&mut self, config: &CellConfig) -> Result<u32, FieldError> {
        let ts = config.study.control_period;
        let steps = (config.study.episode / ts).round() as usize;
        let path = config.trajectory.to_path();
        let PlantParams { a1, a2, .. } = config.plant.arm();
        if let Some(i) = self.references.iter().position(|(p, arm, _)| *p == path && *arm == [a1, a2]) {
            return Ok(i as u32);
        }
        let r = Reference::build(&path, a1, a2, ts, steps).map_err(|e| {
            FieldError::new("trajectory", format!("{e} (the reach of plant.link_lengths = [{a1}, {a2}])"))
        })?;
        self.references.push((path, [a1, a2], r));
        Ok(self.references.len() as u32 - 1)
    }

    fn predictor(&mut self, spec: &str) -> Result<u32, FieldError> {
        let base_dir = self.base_dir;
        intern(&mut self.predictor_specs, &mut self.predictors, spec, || {
            load_predictor(spec, base_dir).map_err(|e| FieldError::new("residual.weights", e.to_string()))
        })
    }

    fn classifier(&mut self, spec: &str) -> Result<u32, FieldError> {
        let base_dir = self.base_dir;
        intern(&mut self.classifier_specs, &mut self.classifiers, spec, || {
            load_classifier(spec, base_dir).map_err(|e| FieldError::new("detector.classifier", e.to_string()))
        })
    }

    /// The study-wide context the engines read.
    pub(super) fn context(self, study: &StudySection, evaluate: Option<EvalGrid>) -> Context {
        Context {
            seed: study.seed,
            ts: study.control_period,
            steps: (study.episode / study.control_period).round() as u32,
            substeps: study.substeps,
            references: self.references.into_iter().map(|(_, _, r)| r).collect(),
            predictors: self.predictors.into_iter().map(|(_, w)| w).collect(),
            classifiers: self.classifiers.into_iter().map(|(_, w)| w).collect(),
            evaluate,
        }
    }
}

/// The index of the net `spec` names: read once (`load` gives its name and
/// weights), and a net met under another spec kept once.
fn intern<T>(
    specs: &mut Vec<(String, u32)>,
    nets: &mut Vec<(String, T)>,
    spec: &str,
    load: impl FnOnce() -> Result<(String, T), FieldError>,
) -> Result<u32, FieldError> {
    if let Some(&(_, i)) = specs.iter().find(|(s, _)| s == spec) {
        return Ok(i);
    }
    let (name, net) = load()?;
    let i = match nets.iter().position(|(n, _)| *n == name) {
        Some(i) => i as u32,
        None => {
            nets.push((name, net));
            nets.len() as u32 - 1
        }
    };
    specs.push((spec.to_string(), i));
    Ok(i)
}

impl Study {
    /// σ̂_r of every cell as its generator feeds its net: the net's own for
    /// series-parallel (and the i.i.d. null model, whose σ̂_r only scales
    /// traces), recalibrated once per (net, W) for the parallel generator,
    /// then measured at the cell's noise where it asks for `at_noise`.
    /// Errors name the cell, the field and why.
    pub(super) fn resolve_sigma_r(&mut self) -> Result<(), (usize, &'static str, String)> {
        let mut parallel: Vec<((u32, u32), [Real; 6])> = Vec::new();
        for i in 0..self.cells.len() {
            let res = &self.cells[i].config.residual;
            if res.generator != Generator::Parallel {
                continue;
            }
            let key = (self.cells[i].predictor, res.window);
            let sigma = match parallel.iter().find(|(k, _)| *k == key) {
                Some(&(_, s)) => s,
                None => {
                    let w = &self.context.predictors[key.0 as usize];
                    let s = crate::train::calibrate_sigma_r(w, Generator::Parallel, key.1)
                        .map_err(|e| (i, "residual.generator", e))?;
                    parallel.push((key, s));
                    s
                }
            };
            self.cells[i].sigma_r = sigma;
        }
        self.measure_sigma_at_noise().map_err(|(i, e)| (i, "residual.sigma_r", e))
    }
}
