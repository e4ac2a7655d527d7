// shaders/stages/errors.wgsl (joined in order by gpu::shader_source).
// Stage 1. Rust twin: `errors_stage` in src/engine/lanes.rs.

// Stage 1, errors: the divergence check on the true state at t_k, then the
// true-error windows. False once the instance has stopped.
fn errors_stage(p: Params, l: ptr<function, Live>, k: u32, rq: vec3<f32>) -> bool {
    let err = errors(p, rq, (*l).dq);
    var ok = true;
    for (var j = 0u; j < 3u; j++) {
        ok = ok && finite((*l).dq[j]) && finite((*l).dqd[j]) && err[j] <= DIVERGENCE_LIMIT[j];
    }
    if !ok {
        (*l).s.diverged_step = k;
        (*l).s.alive = 0u;
        return false;
    }
    if k >= p.arm_step && k < p.onset_step {
        (*l).s.pre_n = (*l).s.pre_n + 1.0;
        (*l).pre_sq = (*l).pre_sq + err * err;
    }
    if k >= p.onset_step {
        (*l).s.post_n = (*l).s.post_n + 1.0;
        (*l).post_sq = (*l).post_sq + err * err;
        (*l).post_max = max((*l).post_max, err);
    }
    return true;
}

