//! A study's instances, drawn lazily from a global index: cell-major,
//! replicate-minor (within each block of a round's order), every
//! per-instance draw from the counter generator keyed by the instance's
//! random-number key (docs/MODEL.md §9.4–9.6).

use super::*;

impl Study {
    /// The cell and replicate of instance `index`: in block j of the
    /// instance order (replicates r_{j−1} ≤ r < r_j of every cell,
    /// [`Study::round_ends`]), cell-major, replicate-minor.
    pub fn cell_and_replicate(&self, index: u32) -> (u32, u32) {
        let cells = self.cells.len() as u64;
        let mut at = index as u64;
        for block in self.round_blocks() {
            let width = block.len() as u64;
            if at < cells * width {
                return ((at / width) as u32, block.start + (at % width) as u32);
            }
            at -= cells * width;
        }
        panic!("instance {index} beyond the study's {} instances", self.instance_count())
    }

    /// The index of replicate `replicate` of cell `cell`
    /// ([`Study::cell_and_replicate`] inverted).
    pub fn index_of(&self, cell: u32, replicate: u32) -> u32 {
        let cells = self.cells.len() as u32;
        let block = self.round_blocks().find(|b| b.contains(&replicate));
        let Some(b) = block else { panic!("replicate {replicate} beyond the study's {}", self.replicates) };
        cells * b.start + cell * b.len() as u32 + (replicate - b.start)
    }

    /// The instance with global index `index` ([`Study::cell_and_replicate`]).
    /// Per-instance draws come from the setup stream of its random-number
    /// key: the replicate (common random numbers) or cell · R + replicate
    /// (the index, but for a round's R: [`Study::key_stride`]).
    pub fn instance(&self, index: u32) -> Instance {
        assert!(!self.sigma_r_pending, "a study's σ̂_r is measured (Study::measure_sigma_r) before it draws instances");
        let (cell_idx, replicate) = self.cell_and_replicate(index);
        let cell = &self.cells[cell_idx as usize];
        let c = &cell.config;
        let ts = self.context.ts;
        let seed = self.seed;
        let rng_key = if c.study.common_random_numbers { replicate } else { cell_idx * self.key_stride + replicate };
        let u = |channel: u32| rng::uniform(seed, rng_key, rng::SETUP_STEP, channel);

        let mut plant = c.plant.arm();
        plant.payload = c.plant.payload.draw(|| u(rng::DRAW_PAYLOAD));
        plant.friction = c.plant.friction.nominal();
        plant.dist_offset = c.plant.disturbance_offset.get();
        plant.dist_amplitude = c.plant.disturbance_amplitude.get();
        plant.dist_freq = c.plant.disturbance_freq.get();

        let f = &c.fault;
        let onset = match &f.onset {
            Some(p) => p.draw(|| u(rng::DRAW_ONSET)),
            None => 0.5 * self.episode,
        };
        let ctl = &c.controller;
        let gains = Gains {
            mbar: ctl.mbar.nominal(),
            kd: ctl.kd.nominal(),
            k1: ctl.k1.nominal(),
            k2: ctl.k2.nominal(),
            torque_limit: ctl.torque_limit.map(|t| t.get()).unwrap_or([Real::INFINITY; 3]),
            alpha: ctl.alpha,
            phi: ctl.phi.nominal(),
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
            magnitude: f.magnitude.draw(|| u(rng::DRAW_MAGNITUDE)),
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

        let mut inst = Instance {
            plant,
            gains,
            fault,
            detector,
            noise_sigma: c.noise.sigma.nominal(),
            resolution: c.noise.resolution.get(),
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
        };
        // The drawn arm, friction, noise and gains: the plant and the
        // controller take the draw; the hold and the reference keep the
        // nominal arm set above.
        for d in DRAWABLE {
            let spec = (d.spec)(c);
            if spec.is_drawn() {
                (d.set)(&mut inst, spec.draw(|| u(d.channel)));
            }
        }
        inst
    }

    pub fn instances(&self) -> Vec<Instance> {
        (0..self.instance_count() as u32).map(|i| self.instance(i)).collect()
    }
}

/// A field that may be drawn per instance, other than payload and the
/// fault's (docs/MODEL.md §9.3, §9.5): its path (runs.parquet's column,
/// list elements counted from 1), its setup channel, where the study gives
/// it and where the instance keeps it.
pub struct Drawable {
    pub path: &'static str,
    pub channel: u32,
    spec: fn(&CellConfig) -> &Param,
    set: fn(&mut Instance, Real),
    pub get: fn(&Instance) -> Real,
}

macro_rules! drawable {
    ($path:literal, $channel:expr, |$c:ident| $spec:expr, |$i:ident| $place:expr) => {
        Drawable {
            path: $path,
            channel: $channel,
            spec: |$c: &CellConfig| &$spec,
            set: |$i: &mut Instance, v: Real| $place = v,
            get: |$i: &Instance| $place,
        }
    };
}

/// Every drawable field, in channel order.
pub const DRAWABLE: &[Drawable] = &[
    drawable!("plant.link_lengths.1", 4, |c| c.plant.link_lengths[0], |i| i.plant.a1),
    drawable!("plant.link_lengths.2", 5, |c| c.plant.link_lengths[1], |i| i.plant.a2),
    drawable!("plant.com_distances.1", 6, |c| c.plant.com_distances[0], |i| i.plant.lc1),
    drawable!("plant.com_distances.2", 7, |c| c.plant.com_distances[1], |i| i.plant.lc2),
    drawable!("plant.masses.1", 8, |c| c.plant.masses[0], |i| i.plant.m1),
    drawable!("plant.masses.2", 9, |c| c.plant.masses[1], |i| i.plant.m2),
    drawable!("plant.masses.3", 10, |c| c.plant.masses[2], |i| i.plant.m3),
    drawable!("plant.inertias.1", 11, |c| c.plant.inertias[0], |i| i.plant.i1),
    drawable!("plant.inertias.2", 12, |c| c.plant.inertias[1], |i| i.plant.i2),
    drawable!("plant.inertias.3", 13, |c| c.plant.inertias[2], |i| i.plant.i3),
    drawable!("plant.gravity", 14, |c| c.plant.gravity, |i| i.plant.gravity),
    drawable!("plant.friction.1", 15, |c| *c.plant.friction.joint(0), |i| i.plant.friction[0]),
    drawable!("plant.friction.2", 16, |c| *c.plant.friction.joint(1), |i| i.plant.friction[1]),
    drawable!("plant.friction.3", 17, |c| *c.plant.friction.joint(2), |i| i.plant.friction[2]),
    drawable!("noise.sigma.1", 18, |c| *c.noise.sigma.joint(0), |i| i.noise_sigma[0]),
    drawable!("noise.sigma.2", 19, |c| *c.noise.sigma.joint(1), |i| i.noise_sigma[1]),
    drawable!("noise.sigma.3", 20, |c| *c.noise.sigma.joint(2), |i| i.noise_sigma[2]),
    drawable!("controller.mbar.1", 21, |c| *c.controller.mbar.joint(0), |i| i.gains.mbar[0]),
    drawable!("controller.mbar.2", 22, |c| *c.controller.mbar.joint(1), |i| i.gains.mbar[1]),
    drawable!("controller.mbar.3", 23, |c| *c.controller.mbar.joint(2), |i| i.gains.mbar[2]),
    drawable!("controller.kd.1", 24, |c| *c.controller.kd.joint(0), |i| i.gains.kd[0]),
    drawable!("controller.kd.2", 25, |c| *c.controller.kd.joint(1), |i| i.gains.kd[1]),
    drawable!("controller.kd.3", 26, |c| *c.controller.kd.joint(2), |i| i.gains.kd[2]),
    drawable!("controller.k1.1", 27, |c| *c.controller.k1.joint(0), |i| i.gains.k1[0]),
    drawable!("controller.k1.2", 28, |c| *c.controller.k1.joint(1), |i| i.gains.k1[1]),
    drawable!("controller.k1.3", 29, |c| *c.controller.k1.joint(2), |i| i.gains.k1[2]),
    drawable!("controller.k2.1", 30, |c| *c.controller.k2.joint(0), |i| i.gains.k2[0]),
    drawable!("controller.k2.2", 31, |c| *c.controller.k2.joint(1), |i| i.gains.k2[1]),
    drawable!("controller.k2.3", 32, |c| *c.controller.k2.joint(2), |i| i.gains.k2[2]),
    drawable!("controller.phi", 33, |c| c.controller.phi, |i| i.gains.phi),
];

impl Study {
    /// `inst` (an instance of `cell`) with each field the cell draws set to
    /// 0, and those fields' distributions in words: what tells two cells'
    /// draws apart whatever the random-number key (the fault-free partner
    /// of docs/MODEL.md §11.4 is matched on it).
    pub fn without_draws(&self, cell: usize, mut inst: Instance) -> (Instance, String) {
        let config = &self.cells[cell].config;
        let mut specs = String::new();
        for d in DRAWABLE.iter().filter(|d| (d.spec)(config).is_drawn()) {
            (d.set)(&mut inst, 0.0);
            specs += &format!("{}={:?};", d.path, (d.spec)(config));
        }
        (inst, specs)
    }

    /// The drawable fields some cell of this study draws: the columns
    /// runs.parquet records them in.
    pub fn drawn_fields(&self) -> Vec<&'static Drawable> {
        DRAWABLE.iter().filter(|d| self.cells.iter().any(|cell| (d.spec)(&cell.config).is_drawn())).collect()
    }
}
