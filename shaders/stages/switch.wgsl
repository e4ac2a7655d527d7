// shaders/stages/switch.wgsl (joined in order by gpu::shader_source).
// Stage 4. Rust twin: `switch_gain` in src/engine/lanes.rs (model::stages::switch).

// Stage 4, switch: whether the rule switches to K2 now; latches.
// Twin of model::stages::switch (tracking, SwitchRule::fires).
fn switch_gain(p: Params, l: ptr<function, Live>, k: u32, dqm: vec3<f32>, fired: u32) {
    let tracking = any(abs(dqm) > vec3<f32>(p.alpha));
    let alarm = fired != 0u;
    var switch_now = false;
    if p.switching == SWITCH_DETECTOR {
        switch_now = alarm;
    } else if p.switching == SWITCH_TRACKING {
        switch_now = tracking;
    } else if p.switching == SWITCH_EITHER {
        switch_now = alarm || tracking;
    } else if p.switching == SWITCH_ORACLE {
        switch_now = k >= p.oracle_step;
    }
    if switch_now {
        if (*l).s.switch_step == NO_STEP {
            (*l).s.switch_step = k;
        }
        (*l).s.switched = 1u;
    }
}

