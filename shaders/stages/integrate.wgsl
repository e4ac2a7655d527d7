// shaders/stages/integrate.wgsl (joined in order by gpu::shader_source).
// Stage 7. Rust twin: `integrate` in src/engine/lanes.rs (model::stages::integrate::rk4).

// Stage 7, integrate: the actuator fault, then RK4 on the deviation over
// [t_k, t_k+1] with the torque held; then the histories move one step.
fn integrate(p: Params, l: ptr<function, Live>, k: u32, dqm: vec3<f32>, tau: vec3<f32>, disturbed: bool) {
    var applied = tau;
    if p.kind == FAULT_LOE && k >= p.onset_step {
        for (var j = 0u; j < 3u; j++) {
            if hits(p, j) {
                applied[j] = tau[j] * (1.0 - p.magnitude);
            }
        }
    }
    let t = f32(k) * g.ts;
    let hstep = g.ts / f32(g.substeps);
    let half = 0.5 * hstep;
    let sixth = hstep / 6.0;
    let tr = p.trajectory;
    // A substep's end row is the next one's start: read once, carried.
    var r0 = fine_row(tr, k * 2u * g.substeps);
    for (var i = 0u; i < g.substeps; i++) {
        let fr = k * 2u * g.substeps + 2u * i;
        let r1 = fine_row(tr, fr + 1u);
        let r2 = fine_row(tr, fr + 2u);
        // Twin of model::stages::integrate::rk4 (node 0 r0, 1 r1, 2 r2).
        let t0 = t + f32(i) * hstep;
        let q = (*l).dq;
        let qd = (*l).dqd;
        let k1 = deviation_accel(p, r0, q, qd, applied, t0, disturbed);
        let q2 = q + qd * half;
        let qd2 = qd + k1 * half;
        let k2 = deviation_accel(p, r1, q2, qd2, applied, t0 + half, disturbed);
        let q3 = q + qd2 * half;
        let qd3 = qd + k2 * half;
        let k3 = deviation_accel(p, r1, q3, qd3, applied, t0 + half, disturbed);
        let q4 = q + qd3 * hstep;
        let qd4 = qd + k3 * hstep;
        let k4 = deviation_accel(p, r2, q4, qd4, applied, t0 + hstep, disturbed);
        (*l).dq = q + (qd + qd2 * 2.0 + qd3 * 2.0 + qd4) * sixth;
        (*l).dqd = qd + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * sixth;
        r0 = r2;
    }
    (*l).tau_prev = tau;
    // Each δq_m stays relative to its own step's reference; the
    // corrections vel_corr and acc_corr carry the reference's differences.
    (*l).dqm_prev2 = (*l).dqm_prev;
    (*l).dqm_prev = dqm;
}

