// The FP32 peak this adapter reaches on plain fused multiply-adds: eight
// independent vec4 chains per invocation (enough to hide FMA latency), so
// one loop iteration is 32 FMAs = 64 flops. `bench` divides the simulation's
// flop rate by this figure.

struct Settings {
    iterations: u32,
    m: f32,
    b: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> settings: Settings;
@group(0) @binding(1) var<storage, read_write> sink: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = f32(gid.x) * 1e-9;
    var a0 = vec4<f32>(s, s + 0.01, s + 0.02, s + 0.03);
    var a1 = a0 + 0.1;
    var a2 = a0 + 0.2;
    var a3 = a0 + 0.3;
    var a4 = a0 + 0.4;
    var a5 = a0 + 0.5;
    var a6 = a0 + 0.6;
    var a7 = a0 + 0.7;
    let m = vec4<f32>(settings.m);
    let b = vec4<f32>(settings.b);
    for (var i = 0u; i < settings.iterations; i++) {
        a0 = fma(a0, m, b);
        a1 = fma(a1, m, b);
        a2 = fma(a2, m, b);
        a3 = fma(a3, m, b);
        a4 = fma(a4, m, b);
        a5 = fma(a5, m, b);
        a6 = fma(a6, m, b);
        a7 = fma(a7, m, b);
    }
    let t = a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7;
    sink[gid.x] = t.x + t.y + t.z + t.w;
}
