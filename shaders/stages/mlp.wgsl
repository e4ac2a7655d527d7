// shaders/stages/mlp.wgsl (joined in order by gpu::shader_source).
// Rust twin: `forward` in src/engine/lanes.rs (src/model/mlp.rs in f64).

// ---- The MLPs, from workgroup memory ----

// Raw inputs x → de-normalised outputs, for the net at word `base` with
// n_in inputs, n_hid tanh units and n_out outputs. The second layer is
// accumulated while the hidden units are formed, in the same order of
// additions as a layer-by-layer pass.
fn forward(base: u32, n_in: u32, n_hid: u32, n_out: u32, x: array<f32, MAX_IN>) -> array<f32, MAX_OUT> {
    let w1 = base;
    let b1 = w1 + n_hid * n_in;
    let w2 = b1 + n_hid;
    let b2 = w2 + n_out * n_hid;
    let in_mean = b2 + n_out;
    let in_inv_std = in_mean + n_in;
    let out_mean = in_inv_std + n_in;
    let out_std = out_mean + n_out;
    // Loops over inputs and outputs run to the constants MAX_IN and MAX_OUT
    // (guarded by n_in, n_out), so a driver can unroll them and keep xn and
    // acc in registers; the additions are the same, in the same order.
    var xn: array<f32, MAX_IN>;
    for (var i = 0u; i < MAX_IN; i++) {
        if i < n_in {
            xn[i] = (x[i] - wmem[in_mean + i]) * wmem[in_inv_std + i];
        }
    }
    var acc: array<f32, MAX_OUT>;
    for (var o = 0u; o < MAX_OUT; o++) {
        if o < n_out {
            acc[o] = wmem[b2 + o];
        }
    }
    for (var j = 0u; j < n_hid; j++) {
        var a = wmem[b1 + j];
        for (var i = 0u; i < MAX_IN; i++) {
            if i < n_in {
                a = a + xn[i] * wmem[w1 + j * n_in + i];
            }
        }
        let hj = tanh1(a);
        for (var o = 0u; o < MAX_OUT; o++) {
            if o < n_out {
                acc[o] = acc[o] + hj * wmem[w2 + o * n_hid + j];
            }
        }
    }
    var out: array<f32, MAX_OUT>;
    for (var o = 0u; o < MAX_OUT; o++) {
        if o < n_out {
            out[o] = acc[o] * wmem[out_std + o] + wmem[out_mean + o];
        }
    }
    return out;
}

