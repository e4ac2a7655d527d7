// shaders/stages/plant.wgsl (joined in order by gpu::shader_source).
// Rust twins: `errors`, `accel` and `deviation_accel` in src/engine/lanes.rs,
// with model::stages::integrate's `coriolis` and `solve_mass` marked below.

// ---- Plant ----

// |q_ref − q| per joint and |FK(q_ref) − FK(q)| for q = q_ref + d, with
// cos(a + d) − cos a = −2 sin(a + d/2) sin(d/2) and its sine twin.
fn errors(p: Params, q_ref: vec3<f32>, d: vec3<f32>) -> vec4<f32> {
    let d12 = d.x + d.y;
    let sc1m = sin_cos(q_ref.x + d.x * 0.5);
    let sc12m = sin_cos(q_ref.x + q_ref.y + d12 * 0.5);
    let sh1 = sin_cos(d.x * 0.5).x;
    let sh12 = sin_cos(d12 * 0.5).x;
    let dx = (p.a1 * sc1m.x * sh1 + p.a2 * sc12m.x * sh12) * -2.0;
    let dy = (p.a1 * sc1m.y * sh1 + p.a2 * sc12m.y * sh12) * 2.0;
    let dz = d.z;
    return vec4<f32>(abs(d.x), abs(d.y), abs(d.z), sqrt(dx * dx + dy * dy + dz * dz));
}

// q̈ from the equation of motion, in the order of src/engine/lanes.rs.
fn accel(p: Params, q: vec3<f32>, qd: vec3<f32>, tau: vec3<f32>, t: f32, disturbed: bool) -> vec3<f32> {
    let sc2 = sin_cos(q.y);
    let m11 = p.m_a + p.beta * sc2.y * 2.0;
    let m12 = p.m_c + p.beta * sc2.y;
    let m22 = p.m_c;
    let bs2 = p.beta * sc2.x;
    let cor = vec3<f32>(-bs2 * (qd.x * qd.y * 2.0 + qd.y * qd.y), bs2 * qd.x * qd.x, 0.0);  // twin of stages::integrate::coriolis
    let grav = vec3<f32>(0.0, 0.0, p.gravity3);
    var r: vec3<f32>;
    for (var j = 0u; j < 3u; j++) {
        var bias = cor[j] + grav[j] + p.friction[j] * qd[j];
        if disturbed {
            let s = sin_cos(p.dist_omega[j] * t).x;
            bias = bias + (p.dist_offset[j] + p.dist_amplitude[j] * s);
        }
        r[j] = tau[j] - bias;
    }
    // Twin of model::stages::integrate::solve_mass.
    let det = m11 * m22 - m12 * m12;
    return vec3<f32>((m22 * r.x - m12 * r.y) / det, (m11 * r.y - m12 * r.x) / det, r.z / p.m33);
}

fn fine_row(tr: u32, row: u32) -> array<f32, 9> {
    let b = (tr * g.fine_rows + row) * 3u;
    let a = fine[b];
    let c = fine[b + 1u];
    let d = fine[b + 2u];
    return array<f32, 9>(a.x, a.y, a.z, a.w, c.x, c.y, c.z, c.w, d.x);
}

// δq̈ for one RK4 stage, `r` the reference (q, q̇, q̈) at the stage time.
fn deviation_accel(p: Params, r: array<f32, 9>, dq: vec3<f32>, dqd: vec3<f32>, tau: vec3<f32>, time: f32, disturbed: bool) -> vec3<f32> {
    let q = vec3<f32>(r[0] + dq.x, r[1] + dq.y, r[2] + dq.z);
    let qd = vec3<f32>(r[3] + dqd.x, r[4] + dqd.y, r[5] + dqd.z);
    let a = accel(p, q, qd, tau, time, disturbed);
    return vec3<f32>(a.x - r[6], a.y - r[7], a.z - r[8]);
}

