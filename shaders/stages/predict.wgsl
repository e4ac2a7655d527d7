// shaders/stages/predict.wgsl (joined in order by gpu::shader_source).
// Stage 6. Rust twin: `predict` in src/engine/lanes.rs.

// Stage 6, predict: the residual generator's (q, q̇) for k + 1, kept
// relative to the reference at k + 1.
fn predict(p: Params, l: ptr<function, Live>, k: u32, row: StepRow, dm: array<f32, 6>, tau: vec3<f32>) {
    var dstate = dm;
    if p.parallel != 0u && k >= 1u && k % p.window != 0u {
        dstate = (*l).dpred;
    }
    let refs6 = array<f32, 6>(row.q_hi[0], row.q_hi[1], row.q_hi[2], row.qd[0], row.qd[1], row.qd[2]);
    var x: array<f32, MAX_IN>;
    for (var i = 0u; i < 6u; i++) {
        x[i] = refs6[i] + dstate[i];
    }
    x[6] = tau.x;
    x[7] = tau.y;
    x[8] = tau.z;
    let y = forward(0u, INPUTS, HIDDEN, OUTPUTS, x);
    for (var c = 0u; c < 6u; c++) {
        if INCREMENT {
            (*l).dpred[c] = dstate[c] + y[c] - row.inc[c];
        } else {
            let below = select(0.0, row.q_lo[c % 3u], c < 3u);
            (*l).dpred[c] = ((y[c] - refs6[c]) - below) - row.inc[c];
        }
    }
}

