//! The f32 host side shared by the lanes engine and the GPU: the study's
//! reference paths and nets rounded to f32 once per run, in the form the
//! deviation-state engines read, and the one conversion of a final
//! [`State32`] into an [`Outcome`].
//!
//! Every difference of reference values is taken in f64 here, once, so
//! neither engine ever subtracts two large f32 numbers (docs/MODEL.md §12).

use super::layout::{NO_STEP, State32, StepRow32};
use crate::Real;
use crate::model::detector::Alarm;
use crate::model::evaluate::EvalAlarm;
use crate::model::instance::{Accumulated, Consistency, Context, Instance, Outcome, Window, finish};
use crate::model::mlp::{Mlp, Target};
use crate::model::plant::Vec3;
use crate::model::trajectory::Reference;

/// An MLP in f32 with precomputed reciprocal input spreads.
#[derive(Clone, Debug)]
pub struct Mlp32 {
    pub inputs: usize,
    pub hidden: usize,
    pub outputs: usize,
    pub w1: Vec<f32>,
    pub b1: Vec<f32>,
    pub w2: Vec<f32>,
    pub b2: Vec<f32>,
    pub in_mean: Vec<f32>,
    pub in_inv_std: Vec<f32>,
    pub out_mean: Vec<f32>,
    pub out_std: Vec<f32>,
}

impl Mlp32 {
    pub fn from_f64(m: &Mlp) -> Mlp32 {
        let f = |v: &Vec<Real>| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        Mlp32 {
            inputs: m.inputs,
            hidden: m.hidden,
            outputs: m.outputs,
            w1: f(&m.w1),
            b1: f(&m.b1),
            w2: f(&m.w2),
            b2: f(&m.b2),
            in_mean: f(&m.in_mean),
            in_inv_std: m.in_std.iter().map(|&s| (1.0 / s) as f32).collect(),
            out_mean: f(&m.out_mean),
            out_std: f(&m.out_std),
        }
    }

    /// The words as the shader reads them: w1, b1, w2, b2, in_mean,
    /// in_inv_std, out_mean, out_std.
    pub fn words(&self) -> Vec<f32> {
        [&self.w1, &self.b1, &self.w2, &self.b2, &self.in_mean, &self.in_inv_std, &self.out_mean, &self.out_std]
            .into_iter()
            .flatten()
            .copied()
            .collect()
    }
}

/// A residual generator's net and what it predicts.
#[derive(Clone, Debug)]
pub struct Net32 {
    pub mlp: Mlp32,
    /// The net predicts the increment (q, q̇)_{k+1} − (q, q̇)_k.
    pub increment: bool,
}

/// The study context in f32, built once per run.
pub struct Tables32 {
    pub seed: u64,
    /// t_s in f32 (the engines' clock) and in f64 (the outcomes' clock).
    pub ts: f32,
    pub ts64: Real,
    pub steps: u32,
    pub substeps: u32,
    /// One row per path and control step, path-major.
    pub step_rows: Vec<StepRow32>,
    /// (q, q̇, q̈)_ref at every RK4 stage time t_k + i h/2, i = 0 … 2S−1,
    /// row k·2S + i, and one final row at K t_s: `fine_rows` per path.
    pub fine: Vec<[f32; 9]>,
    pub fine_rows: u32,
    pub predictors: Vec<Net32>,
    pub classifiers: Vec<Mlp32>,
    /// The settings evaluated in one pass, if any (docs/MODEL.md §7).
    pub evaluate: Option<crate::model::evaluate::EvalGrid>,
}

impl Tables32 {
    pub fn new(ctx: &Context) -> Tables32 {
        let fine_rows = ctx.steps * 2 * ctx.substeps + 1;
        let mut t = Tables32 {
            seed: ctx.seed,
            ts: ctx.ts as f32,
            ts64: ctx.ts,
            steps: ctx.steps,
            substeps: ctx.substeps,
            step_rows: Vec::with_capacity(ctx.references.len() * ctx.steps as usize),
            fine: Vec::with_capacity(ctx.references.len() * fine_rows as usize),
            fine_rows,
            predictors: ctx
                .predictors
                .iter()
                .map(|p| Net32 { mlp: Mlp32::from_f64(&p.net), increment: p.target == Target::Increment })
                .collect(),
            classifiers: ctx.classifiers.iter().map(|c| Mlp32::from_f64(&c.net)).collect(),
            evaluate: ctx.evaluate.clone(),
        };
        for r in &ctx.references {
            assert_eq!(r.rows.len(), ctx.steps as usize, "a reference has one row per control step");
            t.step_rows.extend(step_rows(r));
            t.fine.extend(stage_rows(r, ctx.substeps));
        }
        t
    }

    /// The row of `path` at control step k.
    #[inline(always)]
    pub fn row(&self, path: u32, k: u32) -> &StepRow32 {
        &self.step_rows[(path * self.steps + k) as usize]
    }

    /// Row `i` of the RK4 stage table of `path`.
    #[inline(always)]
    pub fn fine_row(&self, path: u32, i: usize) -> &[f32; 9] {
        &self.fine[path as usize * self.fine_rows as usize + i]
    }

    /// The outcome columns of one instance's final state (with its one-pass
    /// alarms, empty without `[evaluate]`). Times are steps
    /// times the f64 t_s, as on the f64 engine: the f32 clock is the
    /// engines' business, not the outcomes'.
    pub fn outcome(&self, inst: &Instance, s: &State32, evaluated: Vec<EvalAlarm>) -> Outcome {
        finish(inst, self.steps, self.ts64, accumulated(s, evaluated))
    }
}

fn f3(v: Vec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// One path's per-step rows: q_ref split as hi + lo (both f32, so
/// differences stay exact), and the reference's differences in f64.
fn step_rows(r: &Reference) -> Vec<StepRow32> {
    let n = r.rows.len();
    let ts = r.ts;
    let q = |k: usize| r.rows[k].q;
    (0..n)
        .map(|k| {
            let hi = f3(q(k));
            StepRow32 {
                q_hi: hi,
                q_lo: std::array::from_fn(|j| (q(k)[j] - hi[j] as f64) as f32),
                qd: f3(r.rows[k].qd),
                qdd: f3(r.rows[k].qdd),
                vel_corr: if k >= 1 { f3(r.rows[k].qd - (q(k) - q(k - 1)) / ts) } else { [0.0; 3] },
                acc_corr: if k >= 2 { f3((q(k) - q(k - 1) * 2.0 + q(k - 2)) / (ts * ts)) } else { [0.0; 3] },
                inc: if k + 1 < n {
                    let (a, b) = (&r.rows[k], &r.rows[k + 1]);
                    let dq = b.q - a.q;
                    let dqd = b.qd - a.qd;
                    [dq.x, dq.y, dq.z, dqd.x, dqd.y, dqd.z].map(|x| x as f32)
                } else {
                    [0.0; 6]
                },
            }
        })
        .collect()
}

/// (q, q̇, q̈)_ref at every RK4 stage time of one path.
fn stage_rows(r: &Reference, substeps: u32) -> Vec<[f32; 9]> {
    let per_step = 2 * substeps as usize;
    let h = r.ts / substeps as f64;
    (0..=r.rows.len() * per_step)
        .map(|i| {
            let j = r.at(i as f64 * 0.5 * h);
            [j.q.x, j.q.y, j.q.z, j.qd.x, j.qd.y, j.qd.z, j.qdd.x, j.qdd.y, j.qdd.z].map(|x| x as f32)
        })
        .collect()
}

/// The accumulators of one instance's final state, as [`finish`] takes them.
fn accumulated(s: &State32, evaluated: Vec<EvalAlarm>) -> Accumulated {
    let step = |k: u32| (k != NO_STEP).then_some(k);
    let window = |n: f32, sq: &[f32; 4], max: Option<&[f32; 4]>| Window {
        n: n as u32,
        sq: sq.map(|x| x as Real),
        max: max.map_or([0.0; 4], |m| m.map(|x| x as Real)),
    };
    Accumulated {
        alarm: step(s.alarm_step).map(|k| Alarm { step: k, joint: s.alarm_joint }),
        switch_step: step(s.switch_step),
        diverged_step: step(s.diverged_step),
        pre: window(s.pre_n, &s.pre_sq, None),
        post: window(s.post_n, &s.post_sq, Some(&s.post_max)),
        meas_post: window(s.post_n, &s.meas_sq, None),
        tau_sq: s.tau_sq.map(|x| x as Real),
        tau_peak: s.tau_peak.map(|x| x as Real),
        tau_tv: s.tau_tv.map(|x| x as Real),
        exposure_steps: s.exposure as u32,
        evaluated,
        consistency: Consistency {
            n: s.z_n as u32,
            sum: s.z_sum.map(|x| x as Real),
            sq: s.z_sq.map(|x| x as Real),
            lag: s.z_lag.map(|x| x as Real),
        },
    }
}
