//! Counter-based random numbers: Philox4x32-10 (Salmon et al., SC'11).
//!
//! Every random number in a study is a pure function of
//! (study seed, instance index, step, channel), so results do not depend on
//! batching, sharding, thread count or backend. Only 32-bit integer operations
//! are used (the 32×32→64 multiply is done in 16-bit halves), so WGSL, which
//! has no 64-bit integers, computes the very same stream.

const PHILOX_M0: u32 = 0xD251_1F53;
const PHILOX_M1: u32 = 0xCD9E_8D57;
const PHILOX_W0: u32 = 0x9E37_79B9;
const PHILOX_W1: u32 = 0xBB67_AE85;

/// The step value used for per-instance draws made before the episode starts
/// (fault magnitude, onset, joint): no control step ever reaches it.
pub const SETUP_STEP: u32 = u32::MAX;

/// Channels of the per-step stream. Measurement noise on joint j uses
/// `MEAS_NOISE + j`; the extra noise of a `noise` sensor fault uses
/// `FAULT_NOISE + j` (j = 0, 1, 2).
pub const MEAS_NOISE: u32 = 0;
pub const FAULT_NOISE: u32 = 3;
/// 6–11: the i.i.d. N(0, 1) residual z_c of the `iid` null model.
pub const IID_RESIDUAL: u32 = 6;

/// Channels of the setup stream (step = [`SETUP_STEP`]).
pub const DRAW_MAGNITUDE: u32 = 0;
pub const DRAW_ONSET: u32 = 1;
pub const DRAW_JOINTS: u32 = 2;
pub const DRAW_PAYLOAD: u32 = 3;

/// High and low words of the 64-bit product a·b: one widening multiply.
#[inline(always)]
pub fn mulhilo32(a: u32, b: u32) -> (u32, u32) {
    let p = a as u64 * b as u64;
    ((p >> 32) as u32, p as u32)
}

/// [`mulhilo32`] from 16-bit halves, in 32-bit operations only: the form
/// the shader runs where the adapter lacks 64-bit integers
/// (shaders/mulhilo_int32.wgsl), held here to the widening product. The
/// CPU used it too until it showed as most of a compare answer's time
/// (its bootstrap draws), where the product takes one instruction.
pub fn mulhilo32_halves(a: u32, b: u32) -> (u32, u32) {
    let (a_lo, a_hi) = (a & 0xFFFF, a >> 16);
    let (b_lo, b_hi) = (b & 0xFFFF, b >> 16);
    let ll = a_lo * b_lo;
    let lh = a_lo * b_hi;
    let hl = a_hi * b_lo;
    let hh = a_hi * b_hi;
    // Middle column: carries out of bit 32 are counted explicitly.
    let mid = (ll >> 16) + (lh & 0xFFFF) + (hl & 0xFFFF);
    let lo = (mid << 16) | (ll & 0xFFFF);
    let hi = hh + (lh >> 16) + (hl >> 16) + (mid >> 16);
    (hi, lo)
}

/// Philox4x32 with 10 rounds.
pub fn philox4x32_10(counter: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    let mut c = counter;
    let mut k = key;
    for round in 0..10 {
        if round > 0 {
            k[0] = k[0].wrapping_add(PHILOX_W0);
            k[1] = k[1].wrapping_add(PHILOX_W1);
        }
        let (hi0, lo0) = mulhilo32(PHILOX_M0, c[0]);
        let (hi1, lo1) = mulhilo32(PHILOX_M1, c[2]);
        c = [hi1 ^ c[1] ^ k[0], lo1, hi0 ^ c[3] ^ k[1], lo0];
    }
    c
}

/// The four raw words for one (seed, instance, step, channel).
#[inline]
pub fn raw(seed: u64, instance: u32, step: u32, channel: u32) -> [u32; 4] {
    philox4x32_10([instance, step, channel, 0], [seed as u32, (seed >> 32) as u32])
}

/// Maps a word to the open interval (0, 1): (x + ½) / 2³².
#[inline]
pub fn unit_open(x: u32) -> f64 {
    (x as f64 + 0.5) * (1.0 / 4_294_967_296.0)
}

/// A uniform number in (0, 1) for (seed, instance, step, channel): word 0.
pub fn uniform(seed: u64, instance: u32, step: u32, channel: u32) -> f64 {
    unit_open(raw(seed, instance, step, channel)[0])
}

/// A standard normal number for (seed, instance, step, channel), by Box–Muller
/// on words 0 and 1 (the cosine branch; words 2 and 3 are unused).
pub fn normal(seed: u64, instance: u32, step: u32, channel: u32) -> f64 {
    let w = raw(seed, instance, step, channel);
    let u1 = unit_open(w[0]);
    let u2 = unit_open(w[1]);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A sequential stream for work that is not per step (training): the counter
/// walks (stream, index) with a fixed key, so it is reproducible from the seed.
pub struct Stream {
    seed: u64,
    stream: u32,
    index: u64,
}

impl Stream {
    pub fn new(seed: u64, stream: u32) -> Self {
        Stream { seed, stream, index: 0 }
    }

    fn next_words(&mut self) -> [u32; 4] {
        let i = self.index;
        self.index += 1;
        philox4x32_10(
            [i as u32, (i >> 32) as u32, self.stream, 0x5452_4e47],
            [self.seed as u32, (self.seed >> 32) as u32],
        )
    }

    /// Uniform in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        unit_open(self.next_words()[0])
    }

    /// Uniform integer in 0..n (n > 0), by rejection so it is unbiased.
    pub fn below(&mut self, n: u32) -> u32 {
        let zone = u32::MAX - (u32::MAX % n);
        loop {
            let x = self.next_words()[0];
            if x < zone {
                return x % n;
            }
        }
    }

    /// Fisher–Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u32 + 1) as usize;
            items.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mulhilo_matches_64_bit_product() {
        let mut s = Stream::new(7, 0);
        for _ in 0..10_000 {
            let a = s.next_words()[0];
            let b = s.next_words()[1];
            let p = a as u64 * b as u64;
            assert_eq!(mulhilo32(a, b), ((p >> 32) as u32, p as u32));
            assert_eq!(mulhilo32_halves(a, b), mulhilo32(a, b));
        }
        for (a, b) in [(u32::MAX, u32::MAX), (0, u32::MAX), (0xFFFF, 0x1_0001), (1 << 31, 3)] {
            let p = a as u64 * b as u64;
            assert_eq!(mulhilo32_halves(a, b), ((p >> 32) as u32, p as u32), "{a} · {b}");
        }
    }
}
