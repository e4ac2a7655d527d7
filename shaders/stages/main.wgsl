// shaders/stages/main.wgsl (joined in order by gpu::shader_source).
// The driver. Rust twin: `simulate_block` in src/engine/lanes.rs.

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    for (var i = lid; i < WEIGHT_WORDS; i += WORKGROUP) {
        wmem[i] = weights[i];
    }
    workgroupBarrier();
    let n = gid.x;
    if n >= g.count {
        return;
    }
    let p = params[n];
    let row0 = p.trajectory * g.steps;
    var start: State;
    if g.step_begin == 0u {
        start = initial(p, v3(step_rows[row0].qd));
    } else {
        start = states[n];
    }
    if start.alive == 0u {
        states[n] = start;
        return;
    }
    var l = load(start);
    var disturbed = false;
    for (var j = 0u; j < 3u && HAS_DISTURBANCE; j++) {
        disturbed = disturbed || p.dist_amplitude[j] != 0.0 || p.dist_offset[j] != 0.0;
    }
    let end = min(g.step_end, g.steps);
    for (var k = g.step_begin; k < end; k++) {
        let row = step_rows[row0 + k];
        if !errors_stage(p, &l, k, v3(row.q_hi)) {
            break;
        }
        let m = measure(p, &l, k, row);
        let dm = array<f32, 6>(m.dqm.x, m.dqm.y, m.dqm.z, m.dqdm.x, m.dqdm.y, m.dqdm.z);
        let fired = decide(p, &l, k, dm, n);
        switch_gain(p, &l, k, m.dqm, fired);
        let tau = control(p, &l, k, row, m);
        predict(p, &l, k, row, dm, tau);
        integrate(p, &l, k, m.dqm, tau, disturbed);
    }
    states[n] = store(l);
}
