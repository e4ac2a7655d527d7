// shaders/stages/control.wgsl (joined in order by gpu::shader_source).
// Stage 5. Rust twin: `control` in src/engine/lanes.rs (model::stages::control).

// Stage 5, control (Rust twin: model::stages::control, called by
// engine/lanes.rs control): τ_k of the switched TDC (e = −δq_m, ė = −δq̇_m),
// clamped, with the torque and measured-error accumulators.
fn control(p: Params, l: ptr<function, Live>, k: u32, row: StepRow, m: Measured) -> vec3<f32> {
    let ts = g.ts;
    let g_nom = vec3<f32>(0.0, 0.0, p.gravity_nominal);
    let rqdd = v3(row.qdd);
    let acc_corr = v3(row.acc_corr);
    var tau: vec3<f32>;
    for (var j = 0u; j < 3u; j++) {
        let gain = select(p.k1[j], p.k2[j], (*l).s.switched != 0u);
        let e = -m.dqm[j];
        let ed = -m.dqdm[j];
        let sv = ed + p.kd[j] * e;
        let sgn = select(-1.0, 1.0, sv >= 0.0);
        let sat = min(max(sv * p.inv_phi, -1.0), 1.0);
        let sw = select(sgn, sat, p.sat != 0u);
        let desired = rqdd[j] + p.kd[j] * ed + gain * sw;
        var base: f32;
        if k < 2u {
            base = g_nom[j];
        } else {
            let qdd_est = (m.dqm[j] - (*l).dqm_prev[j] * 2.0 + (*l).dqm_prev2[j]) / (ts * ts) + acc_corr[j];
            base = (*l).tau_prev[j] - p.mbar[j] * qdd_est;
        }
        let lim = p.torque_limit[j];
        tau[j] = min(max(base + p.mbar[j] * desired, -lim), lim);
    }
    (*l).tau_sq = (*l).tau_sq + tau * tau;
    (*l).tau_peak = max((*l).tau_peak, abs(tau));
    if k >= 1u {
        (*l).tau_tv = (*l).tau_tv + abs(tau - (*l).tau_prev);
    }
    if k >= p.onset_step {
        let merr = errors(p, v3(row.q_hi), m.dqm);
        (*l).meas_sq = (*l).meas_sq + merr * merr;
    }
    return tau;
}

