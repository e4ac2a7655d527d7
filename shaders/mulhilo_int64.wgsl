// (hi, lo) of the 64-bit product in one 64-bit multiply: appended to
// the joined stages instead of mulhilo_int32.wgsl where the adapter has
// SHADER_INT64 (src/engine/gpu.rs). The product is exact either way, so
// both give the same bits.
fn mulhilo(a: u32, b: u32) -> vec2<u32> {
    let p = u64(a) * u64(b);
    return vec2<u32>(u32(p >> 32u), u32(p));
}
