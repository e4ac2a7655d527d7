// shaders/stages/decide.wgsl (joined in order by gpu::shader_source).
// Stage 3. Rust twins: `decide` in src/engine/lanes.rs and
// `lane_eval::Evals::feed` (evaluate), with model::stages::rule's kernels
// marked below.

// Stage 3, decide: the residual r_k and the decision rule on z = r/σ̂_r,
// then the fault-free exposure. Returns the joint the alarm names at this
// step (0: none).
fn decide(p: Params, l: ptr<function, Live>, k: u32, dm: array<f32, 6>, n: u32) -> u32 {
    let armed = k >= 1u && k >= p.arm_step;
    let watching = armed && (*l).s.alarm_step == NO_STEP;
    let evaluating = HAS_EVAL && armed && g.eval_stride != 0u && evals[n * g.eval_stride + EV_REMAINING] != 0u;
    let fault_free_end = select(p.onset_step, NO_STEP, p.kind == FAULT_NONE);
    // The residual's consistency is measured on every armed fault-free step.
    let consistent = armed && k < fault_free_end;
    var fired = 0u;
    if watching || evaluating || consistent {
        var z: array<f32, 6>;
        for (var c = 0u; c < 6u; c++) {
            if p.iid != 0u {
                // The null model: z i.i.d. N(0, 1).
                z[c] = normal(p.rng_key, k, CH_IID_RESIDUAL + c);
            } else {
                z[c] = (dm[c] - (*l).dpred[c]) * p.inv_sigma[c];
            }
        }
        if p.rule == RULE_THRESHOLD && watching {
            // Twins of model::stages::rule::threshold_run and run_fires.
            for (var c = 0u; c < 6u; c++) {
                (*l).counts[c] = select(0.0, (*l).counts[c] + 1.0, abs(z[c]) > p.lambda);
                if fired == 0u && (*l).counts[c] >= p.h {
                    fired = c % 3u + 1u;
                }
            }
        } else if HAS_CUSUM && p.rule == RULE_CUSUM && watching {
            // Twins of model::stages::rule::cusum_sum and cusum_fires.
            for (var c = 0u; c < 6u; c++) {
                (*l).cusum[c] = max((*l).cusum[c] + abs(z[c]) - p.cusum_drift, 0.0);
                if fired == 0u && (*l).cusum[c] > p.cusum_threshold {
                    fired = c % 3u + 1u;
                }
            }
        }
        var picked = 0u;
        if HAS_CLASSIFIER && p.rule == RULE_CLASSIFIER {
            var zin: array<f32, MAX_IN>;
            for (var c = 0u; c < 6u; c++) {
                zin[c] = z[c];
            }
            let scores = forward(PRED_WORDS, CLS_IN, CLS_HIDDEN, CLS_OUT, zin);
            // The best score kept in a scalar: scores[best], indexed at run
            // time, would put the array in local memory.
            var best = 0u;
            var top = scores[0];
            for (var c = 1u; c < CLS_OUT; c++) {
                let s = scores[c];
                if s > top {
                    best = c;
                    top = s;
                }
            }
            // Twins of model::stages::rule::class_run and run_fires.
            for (var c = 1u; c < CLS_OUT && watching; c++) {
                let m = select(0.0, (*l).counts[c] + 1.0, best == c);
                (*l).counts[c] = m;
                if fired == 0u && m >= p.h {
                    fired = c;
                }
            }
            picked = best;
        }
        if evaluating {
            evaluate(p, n, k, z, picked);
        }
        if consistent {
            for (var c = 0u; c < 6u; c++) {
                (*l).s.z_sum[c] = (*l).s.z_sum[c] + z[c];
                (*l).s.z_sq[c] = (*l).s.z_sq[c] + z[c] * z[c];
                if (*l).s.z_n > 0.0 {
                    (*l).s.z_lag[c] = (*l).s.z_lag[c] + z[c] * (*l).s.z_prev[c];
                }
                (*l).s.z_prev[c] = z[c];
            }
            (*l).s.z_n = (*l).s.z_n + 1.0;
        }
    }
    if fired != 0u {
        (*l).s.alarm_step = k;
        (*l).s.alarm_joint = fired;
    }
    if watching && k < fault_free_end {
        (*l).s.exposure = (*l).s.exposure + 1.0;
    }
    return fired;
}

// One-pass evaluation of every listed setting on this step's z (the
// lanes engine's `Evaluator`): the alarmed settings of one h form a prefix
// of the ascending list, so only the first quiet one is tested each time.
fn evaluate(p: Params, n: u32, k: u32, z: array<f32, 6>, picked: u32) {
    let b = n * g.eval_stride;
    let armed = evals[b + EV_ARMED] + 1u;
    evals[b + EV_ARMED] = armed;
    var left = evals[b + EV_REMAINING];
    let prefix = b + EV_RING + 6u * g.eval_h_max;
    let alarms = prefix + max(g.eval_h, 1u);
    if p.rule == RULE_THRESHOLD {
        // Channel c exceeds λ for h steps ⇔ min |z_c| over the last h armed steps > λ.
        let w = g.eval_h_max;
        let head = (evals[b + EV_HEAD] + 1u) % w;
        evals[b + EV_HEAD] = head;
        for (var c = 0u; c < 6u; c++) {
            let a = abs(z[c]);
            // A NaN exceeds nothing.
            evals[b + EV_RING + head * 6u + c] = bitcast<u32>(select(-1.0, a, a >= 0.0));
        }
        var m = array<f32, 6>(3.4e38, 3.4e38, 3.4e38, 3.4e38, 3.4e38, 3.4e38);
        var depth = 0u;
        for (var hi = 0u; hi < g.eval_h; hi++) {
            let h = u32(eval_grid[hi]);
            if h > armed {
                break;
            }
            for (; depth < h; depth++) {
                let row = b + EV_RING + ((head + w - depth) % w) * 6u;
                for (var c = 0u; c < 6u; c++) {
                    m[c] = min(m[c], bitcast<f32>(evals[row + c]));
                }
            }
            var li = evals[prefix + hi];
            for (; li < g.eval_lambda; li++) {
                let lambda = eval_grid[g.eval_h + li];
                var ch = 6u;
                for (var c = 6u; c > 0u; c--) {
                    ch = select(ch, c - 1u, m[c - 1u] > lambda);
                }
                if ch == 6u {
                    break;
                }
                evals[alarms + hi * g.eval_lambda + li] = k * 8u + ch;
                left -= 1u;
            }
            evals[prefix + hi] = li;
        }
    } else if p.rule == RULE_CUSUM {
        var gmax = array<f32, 6>();
        for (var c = 0u; c < 6u; c++) {
            let s = max(bitcast<f32>(evals[b + EV_CUSUM + c]) + abs(z[c]) - p.cusum_drift, 0.0);
            evals[b + EV_CUSUM + c] = bitcast<u32>(s);
            gmax[c] = s;
        }
        var i = evals[prefix];
        for (; i < g.eval_cusum; i++) {
            let big_h = eval_grid[g.eval_h + g.eval_lambda + i];
            var ch = 6u;
            for (var c = 6u; c > 0u; c--) {
                ch = select(ch, c - 1u, gmax[c - 1u] > big_h);
            }
            if ch == 6u {
                break;
            }
            evals[alarms + i] = k * 8u + ch;
            left -= 1u;
        }
        evals[prefix] = i;
    } else {
        var counts: array<u32, 3>;
        for (var c = 1u; c < CLS_OUT; c++) {
            let r = select(0u, evals[b + EV_COUNTS + c - 1u] + 1u, picked == c);
            evals[b + EV_COUNTS + c - 1u] = r;
            counts[c - 1u] = r;
        }
        var i = evals[prefix];
        for (; i < g.eval_h; i++) {
            let h = u32(eval_grid[i]);
            var cls = 0u;
            for (var c = 3u; c > 0u; c--) {
                cls = select(cls, c, counts[c - 1u] >= h);
            }
            if cls == 0u {
                break;
            }
            evals[alarms + i] = k * 8u + cls;
            left -= 1u;
        }
        evals[prefix] = i;
    }
    evals[b + EV_REMAINING] = left;
}

