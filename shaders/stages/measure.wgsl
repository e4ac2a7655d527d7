// shaders/stages/measure.wgsl (joined in order by gpu::shader_source).
// Stage 2. Rust twin: `measure` and `encoder` in src/engine/lanes.rs.

// (δq_m, δq̇_m) of one step.
struct Measured {
    dqm: vec3<f32>,
    dqdm: vec3<f32>,
}

// Stage 2, measure: δq_m = q_m − q_ref,k with noise and the sensor fault,
// and the backward-difference velocity δq̇_m.
fn measure(p: Params, l: ptr<function, Live>, k: u32, row: StepRow) -> Measured {
    let t = f32(k) * g.ts;
    let noisy = p.noise_sigma[0] != 0.0 || p.noise_sigma[1] != 0.0 || p.noise_sigma[2] != 0.0;
    let fault_on = p.kind != FAULT_NONE && k >= p.onset_step;
    var dqm = (*l).dq;
    for (var j = 0u; j < 3u; j++) {
        if noisy {
            dqm[j] = dqm[j] + p.noise_sigma[j] * normal(p.rng_key, k, CH_MEAS_NOISE + j);
        }
        if fault_on && hits(p, j) {
            if p.kind == FAULT_BIAS {
                dqm[j] = dqm[j] + p.magnitude;
            } else if p.kind == FAULT_DRIFT {
                dqm[j] = dqm[j] + p.magnitude * (t - p.onset);
            } else if p.kind == FAULT_NOISE {
                dqm[j] = dqm[j] + p.magnitude * normal(p.rng_key, k, CH_FAULT_NOISE + j);
            }
        }
        if p.resolution[j] > 0.0 {
            // The encoder's count c = floor(a / r + ½) of a = q_hi + δq_m.
            let count = floor((row.q_hi[j] + dqm[j]) * p.inv_resolution[j] + 0.5);
            dqm[j] = (count * p.resolution[j] - row.q_hi[j]) - row.q_lo[j];
        }
    }
    if fault_on && p.kind == FAULT_STUCK {
        if (*l).s.frozen_step == NO_STEP {
            // Frozen at q_m,k_f−1; with k_f = 0 at the fault-free q_m,0.
            if k == 0u {
                (*l).frozen = dqm;
                (*l).s.frozen_step = 0u;
            } else {
                (*l).frozen = (*l).dqm_prev;
                (*l).s.frozen_step = k - 1u;
            }
        }
        let rf = step_rows[p.trajectory * g.steps + (*l).s.frozen_step];
        for (var j = 0u; j < 3u; j++) {
            if hits(p, j) {
                // q_m = q_m,frozen: relative to this step's reference.
                let shift = (rf.q_hi[j] - row.q_hi[j]) + (rf.q_lo[j] - row.q_lo[j]);
                dqm[j] = (*l).frozen[j] + shift;
            }
        }
    }
    var dqdm = (*l).dqd;
    if k > 0u {
        dqdm = (dqm - (*l).dqm_prev) / g.ts - v3(row.vel_corr);
    }
    return Measured(dqm, dqdm);
}

