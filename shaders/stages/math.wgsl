// shaders/stages/math.wgsl (joined in order by gpu::shader_source).
// Rust twins: the polynomial sin/cos, exp, tanh and ln of src/engine/simd.rs
// and Philox4x32-10 with its normals in src/model/rng.rs.

fn v3(a: array<f32, 3>) -> vec3<f32> {
    return vec3<f32>(a[0], a[1], a[2]);
}

fn a3(v: vec3<f32>) -> array<f32, 3> {
    return array<f32, 3>(v.x, v.y, v.z);
}

fn finite(x: f32) -> bool {
    // By the bits: a compiler may fold x == x away.
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

// ---- Philox4x32-10 (src/model/rng.rs) ----

// mulhilo(a, b): (hi, lo) of the exact 64-bit product a · b, appended to the
// joined shader by src/engine/gpu.rs from mulhilo_int32.wgsl (16-bit halves,
// every adapter) or mulhilo_int64.wgsl (one 64-bit multiply, where the
// adapter has SHADER_INT64).

// Words 0 and 1 of Philox4x32-10 at counter (instance, step, channel, 0).
fn philox(instance: u32, step: u32, channel: u32) -> vec2<u32> {
    var c0 = instance;
    var c1 = step;
    var c2 = channel;
    var c3 = 0u;
    var k0 = g.seed_lo;
    var k1 = g.seed_hi;
    for (var round = 0u; round < 10u; round++) {
        if round > 0u {
            k0 = k0 + 0x9e3779b9u;
            k1 = k1 + 0xbb67ae85u;
        }
        let p0 = mulhilo(0xd2511f53u, c0);
        let p1 = mulhilo(0xcd9e8d57u, c2);
        let n0 = p1.x ^ c1 ^ k0;
        let n2 = p0.x ^ c3 ^ k1;
        c0 = n0;
        c1 = p1.y;
        c2 = n2;
        c3 = p0.y;
    }
    return vec2<u32>(c0, c1);
}

// ---- Polynomial math (src/engine/simd.rs), same coefficients, same order ----

const PIO2_1: f32 = 1.5703125;
const PIO2_2: f32 = 4.837513e-4;
const PIO2_3: f32 = 7.54979e-8;
const TWO_OVER_PI: f32 = 0.63661977236758134308;
const TAU: f32 = 6.28318530717958647693;

// (sin x, cos x).
fn sin_cos(x: f32) -> vec2<f32> {
    let j = round(x * TWO_OVER_PI);
    let r = ((x - j * PIO2_1) - j * PIO2_2) - j * PIO2_3;
    let z = r * r;
    let s = r + r * z * (-1.6666655e-1 + z * (8.332161e-3 + z * -1.9515296e-4));
    let c = 1.0 - 0.5 * z + z * z * (4.1666646e-2 + z * (-1.3887316e-3 + z * 2.4433157e-5));
    let q = i32(j);
    let swap = (q & 1) != 0;
    let a = select(s, c, swap);
    let b = select(c, s, swap);
    let sn = bitcast<f32>(bitcast<u32>(a) ^ (u32(q & 2) << 30u));
    let cs = bitcast<f32>(bitcast<u32>(b) ^ (u32((q + 1) & 2) << 30u));
    return vec2<f32>(sn, cs);
}

fn exp1(x_in: f32) -> f32 {
    let x = clamp(x_in, -87.0, 88.0);
    let n = round(x * 1.44269504088896340736);
    let r = (x - n * 0.6933594) - n * -2.1219444e-4;
    let p = ((((((1.9875691e-4 * r + 1.3981999e-3) * r + 8.333452e-3) * r + 4.1665796e-2) * r
        + 1.6666665e-1)
        * r
        + 5.0000001e-1)
        * r)
        * r
        + r
        + 1.0;
    return p * bitcast<f32>(u32(i32(n) + 127) << 23u);
}

fn tanh1(x: f32) -> f32 {
    let a = abs(x);
    let z = x * x;
    let small = ((((-5.7049887e-3 * z + 2.0639089e-2) * z - 5.3739716e-2) * z + 1.3331442e-1) * z
        - 3.3333282e-1)
        * z
        * x
        + x;
    let big0 = 1.0 - 2.0 / (exp1(2.0 * min(a, 9.0)) + 1.0);
    let big = bitcast<f32>(bitcast<u32>(big0) | (bitcast<u32>(x) & 0x80000000u));
    return select(big, small, a < 0.625);
}

fn ln1(x: f32) -> f32 {
    let bits = bitcast<u32>(x);
    let e0 = i32((bits >> 23u) & 0xffu) - 126;
    let m0 = bitcast<f32>((bits & 0x807fffffu) | 0x3f000000u);
    let low = m0 < 0.70710678118654752440;
    let e = select(e0, e0 - 1, low);
    let m = select(m0 - 1.0, m0 + m0 - 1.0, low);
    let z = m * m;
    let p = ((((((((7.0376836e-2 * m - 1.151461e-1) * m + 1.1676999e-1) * m - 1.2420141e-1) * m
        + 1.4249323e-1)
        * m
        - 1.6668058e-1)
        * m
        + 2.0000714e-1)
        * m
        - 2.4999994e-1)
        * m
        + 3.333333e-1)
        * m
        * z;
    let ef = f32(e);
    let y = p + ef * -2.1219444e-4 - 0.5 * z;
    return m + y + ef * 0.6933594;
}

// A standard normal number: Box–Muller's cosine branch, u = (x + ½) / 2³².
fn normal(instance: u32, step: u32, channel: u32) -> f32 {
    let w = philox(instance, step, channel);
    let scale = 1.0 / 4294967296.0;
    let u1 = (f32(w.x) + 0.5) * scale;
    let u2 = (f32(w.y) + 0.5) * scale;
    let c = sin_cos(TAU * u2).y;
    return sqrt(-2.0 * ln1(u1)) * c;
}

