//! A study's instances, drawn lazily from a global index: cell-major,
//! replicate-minor, every per-instance draw from the counter generator keyed
//! by the instance's random-number key (docs/MODEL.md §9.4–9.5).

use super::*;

impl Study {
    /// The instance with global index `index`: cell-major, replicate-minor.
    /// Per-instance draws come from the setup stream of its random-number
    /// key: the replicate (common random numbers) or the index.
    pub fn instance(&self, index: u32) -> Instance {
        let cell_idx = index / self.replicates;
        let replicate = index % self.replicates;
        let cell = &self.cells[cell_idx as usize];
        let c = &cell.config;
        let ts = self.context.ts;
        let seed = self.seed;
        let rng_key = if c.study.common_random_numbers { replicate } else { index };
        let u = |channel: u32| rng::uniform(seed, rng_key, rng::SETUP_STEP, channel);

        let mut plant = c.plant.arm();
        plant.payload = c.plant.payload.draw(u(rng::DRAW_PAYLOAD));
        plant.friction = c.plant.friction.get();
        plant.dist_offset = c.plant.disturbance_offset.get();
        plant.dist_amplitude = c.plant.disturbance_amplitude.get();
        plant.dist_freq = c.plant.disturbance_freq.get();

        let f = &c.fault;
        let onset = match f.onset {
            Some(p) => p.draw(u(rng::DRAW_ONSET)),
            None => 0.5 * self.episode,
        };
        let ctl = &c.controller;
        let gains = Gains {
            mbar: ctl.mbar.get(),
            kd: ctl.kd.get(),
            k1: ctl.k1.get(),
            k2: ctl.k2.get(),
            torque_limit: ctl.torque_limit.map(|t| t.get()).unwrap_or([Real::INFINITY; 3]),
            alpha: ctl.alpha,
            phi: ctl.phi,
            m3_nominal: plant.m3,
            g_nominal: plant.gravity,
            law: ctl.law,
            switching: ctl.switching,
            oracle_step: (f.kind != FaultKind::None).then(|| first_step_at(onset + ctl.oracle_delay, ts)),
        };

        let joint_mask = match &f.joints {
            Joints::List(js) => js.iter().fold(0, |m, j| m | 1 << (j - 1)),
            Joints::OneOf { one_of } => {
                let pick = ((u(rng::DRAW_JOINTS) * one_of.len() as Real) as usize).min(one_of.len() - 1);
                1 << (one_of[pick] - 1)
            }
        };
        let fault = FaultParams {
            kind: f.kind,
            joint_mask,
            onset_step: first_step_at(onset, ts),
            magnitude: f.magnitude.draw(u(rng::DRAW_MAGNITUDE)),
            onset,
        };

        let d = &c.detector;
        let sigma_r = cell.sigma_r;
        let detector = DetectorParams {
            rule: d.rule,
            h: d.h,
            arm_step: first_step_at(c.study.t_arm, ts),
            lambda: d.lambda.value(),
            cusum_drift: d.cusum_drift,
            cusum_threshold: d.cusum_threshold,
            sigma_r,
        };

        Instance {
            plant,
            gains,
            fault,
            detector,
            noise_sigma: c.noise.sigma.get(),
            index,
            rng_key,
            cell: cell_idx,
            replicate,
            trajectory: cell.trajectory,
            predictor: cell.predictor,
            classifier: cell.classifier,
            generator: c.residual.generator,
            window: c.residual.window,
            start_at_rest: c.trajectory.start == Start::Rest,
        }
    }

    pub fn instances(&self) -> Vec<Instance> {
        (0..self.instance_count() as u32).map(|i| self.instance(i)).collect()
    }
}
