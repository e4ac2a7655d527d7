//! Full time series of the instances a study marks for tracing
//! (`[study] trace = N`: the first N replicates of every cell).
//!
//! Traces always come from the f64 reference path ([`sim::simulate`] with
//! an observer), whatever backend ran the study: the GPU reads back only
//! per-instance accumulators, and a handful of traced instances costs the
//! CPU nothing. For a run on the f32 or GPU backend, a traced instance's
//! outcome in runs.parquet may therefore differ from its trace by a sign(s)
//! flip (docs/MODEL.md §13); its alarm is the same in all but rare cases.

use polars::prelude::*;
use rayon::prelude::*;

use crate::Real;
use crate::engine::reference::{self as sim, StepRecord};
use crate::model::instance::Instance;
use crate::model::trajectory::forward_kinematics;
use crate::study::Study;

/// The instances of `instances` that the study traces.
pub fn traced<'a>(study: &Study, instances: &'a [Instance]) -> Vec<&'a Instance> {
    instances.iter().filter(|i| i.replicate < study.trace).collect()
}

/// One row per traced instance and control step.
pub fn trace_frame(study: &Study, instances: &[Instance]) -> PolarsResult<DataFrame> {
    let picked = traced(study, instances);
    let ctx = &study.context;
    let runs: Vec<(&Instance, Vec<StepRecord>)> = picked
        .par_iter()
        .map(|inst| {
            let mut rows = Vec::with_capacity(ctx.steps as usize);
            sim::simulate(inst, ctx, Some(&mut |r: &StepRecord| rows.push(*r)));
            (*inst, rows)
        })
        .collect();
    let rows = || runs.iter().flat_map(|(i, rs)| rs.iter().enumerate().map(move |(n, r)| (*i, n, r, rs)));
    let mut cols: Vec<Column> = Vec::new();
    let mut push = |name: &str, values: Vec<Option<Real>>| cols.push(Column::new(name.into(), values));
    let u32s = |f: &dyn Fn(&Instance, &StepRecord) -> u32| rows().map(|(i, _, r, _)| f(i, r)).collect::<Vec<u32>>();
    let index = u32s(&|i, _| i.index);
    let cell = u32s(&|i, _| i.cell);
    let replicate = u32s(&|i, _| i.replicate);
    let k = u32s(&|_, r| r.k);
    let case: Vec<String> = rows().map(|(i, _, _, _)| study.cells[i.cell as usize].case.clone()).collect();
    let label: Vec<String> = rows().map(|(i, _, _, _)| study.cell_label(i.cell as usize)).collect();
    push("t", rows().map(|(_, _, r, _)| Some(r.t)).collect());
    let joints = ["q1", "q2", "q3"];
    for j in 0..3 {
        push(&format!("q_ref_{}", joints[j]), rows().map(|(_, _, r, _)| Some(r.reference.q[j])).collect());
        push(&format!("q_{}", joints[j]), rows().map(|(_, _, r, _)| Some(r.truth.q[j])).collect());
        push(&format!("q_meas_{}", joints[j]), rows().map(|(_, _, r, _)| Some(r.qm[j])).collect());
        push(&format!("tau_{}", joints[j]), rows().map(|(_, _, r, _)| Some(r.tau[j])).collect());
    }
    // Task space: desired, true, measured, and the MLP's prediction of this
    // step's position (made at the step before; none at k = 0).
    let fk = |i: &Instance, q: &crate::model::plant::Vec3| forward_kinematics(i.plant.a1, i.plant.a2, q);
    let predicted = |n: usize, rs: &Vec<StepRecord>| {
        (n > 0).then(|| {
            crate::model::plant::Vec3::new(rs[n - 1].prediction[0], rs[n - 1].prediction[1], rs[n - 1].prediction[2])
        })
    };
    for (a, axis) in ["x", "y", "z"].iter().enumerate() {
        // On the instance's own links, as the xyz error columns (MODEL.md §10.3).
        push(&format!("{axis}_ref"), rows().map(|(i, _, r, _)| Some(fk(i, &r.reference.q)[a])).collect());
        push(axis, rows().map(|(i, _, r, _)| Some(fk(i, &r.truth.q)[a])).collect());
        push(&format!("{axis}_meas"), rows().map(|(i, _, r, _)| Some(fk(i, &r.qm)[a])).collect());
        push(&format!("{axis}_pred"), rows().map(|(i, n, _, rs)| predicted(n, rs).map(|q| fk(i, &q)[a])).collect());
    }
    let channels = ["q1", "q2", "q3", "qd1", "qd2", "qd3"];
    for c in 0..6 {
        push(&format!("residual_{}", channels[c]), rows().map(|(_, _, r, _)| r.residual.map(|x| x[c])).collect());
        push(
            &format!("threshold_{}", channels[c]),
            rows().map(|(i, _, _, _)| Some(i.detector.lambda * i.detector.sigma_r[c])).collect(),
        );
        push(&format!("detector_{}", channels[c]), rows().map(|(_, _, r, _)| Some(r.detector_state[c])).collect());
    }
    // The fault's onset t_f, null in a fault-free run (figures mark it).
    let onset: Vec<Option<Real>> = rows()
        .map(|(i, _, _, _)| (i.fault.kind != crate::model::faults::FaultKind::None).then_some(i.fault.onset))
        .collect();
    cols.push(Column::new("fault_onset".into(), onset));
    let switched: Vec<bool> = rows().map(|(_, _, r, _)| r.switched).collect();
    let alarm: Vec<bool> = rows().map(|(_, _, r, _)| r.alarm.is_some()).collect();
    let mut front = vec![
        Column::new("index".into(), index),
        Column::new("cell".into(), cell),
        Column::new("cell_label".into(), label),
        Column::new("case".into(), case),
        Column::new("replicate".into(), replicate),
        Column::new("k".into(), k),
    ];
    front.extend(cols);
    front.push(Column::new("switched".into(), switched));
    front.push(Column::new("alarm".into(), alarm));
    let height = front[0].len();
    DataFrame::new(height, front)
}
