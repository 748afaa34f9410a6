//! Seeded dropout masks: the randomness of the stochastic forward passes, drawn outside the graphs.
//!
//! Each mask value is 0 with probability p and `1 / (1 - p)` otherwise (inverted dropout, as
//! torch's). The drop probability is quantised to 16 bits, `t = round(p * 65536)`, and a value is
//! dropped when a uniform 16-bit number is below `t`; no float is sampled per element. To spend
//! about 8 random bits per value instead of 16, the comparison is done byte-wise: a first byte
//! `b` from a ChaCha8 stream decides alone unless it equals `t >> 8` (probability 1/256); only
//! then a second byte `c` is drawn and the value is dropped when `c < (t & 0xff)`. The
//! distribution is exactly that of the 16-bit comparison; the effective p is `t / 65536` (at most
//! 7.6e-6 from the nominal p); the scale uses the nominal p.
//!
//! The stream is part of the reproducibility contract: one seed and the same sequence of calls
//! (masks in manifest order, each filled row-major `[E, size]`: first bytes for the whole mask,
//! then the second bytes of the ties in order) give the same masks.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A precomputed dropout rule: the 16-bit threshold and the scale of kept values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DropoutRule {
    /// A value is dropped when its 16 random bits are `< threshold` (0..=65536).
    pub threshold: u32,
    /// The value of a kept element, `1 / (1 - p)`.
    pub scale: f32,
}

impl DropoutRule {
    /// The rule for drop probability `p` (expected in `[0, 1)`, clamped into `[0, 1]`; NaN is 0).
    pub fn new(p: f64) -> Self {
        let p = if p.is_finite() {
            p.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let threshold = (p * 65536.0).round() as u32;
        let scale = if p < 1.0 {
            (1.0 / (1.0 - p)) as f32
        } else {
            0.0
        };
        DropoutRule { threshold, scale }
    }

    /// The drop probability actually used, `threshold / 65536`.
    pub fn effective_p(&self) -> f64 {
        self.threshold as f64 / 65536.0
    }
}

/// The seeded mask source.
#[derive(Debug, Clone)]
pub struct MaskSampler {
    seed: u64,
    rng: ChaCha8Rng,
    /// First random bytes of the current mask (grown to the largest mask once, then reused).
    bytes: Vec<u8>,
}

impl MaskSampler {
    /// A sampler whose stream is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        Self::with_capacity(seed, 0)
    }

    /// A sampler with scratch space for masks of up to `values` values (larger masks grow it
    /// once, which allocates).
    pub fn with_capacity(seed: u64, values: usize) -> Self {
        MaskSampler {
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
            bytes: vec![0; values],
        }
    }

    /// The seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Back to the start of the stream.
    pub fn reset(&mut self) {
        self.rng = ChaCha8Rng::seed_from_u64(self.seed);
    }

    /// A new seed, from the start of its stream.
    pub fn reseed(&mut self, seed: u64) {
        self.seed = seed;
        self.reset();
    }

    /// Fill `out` with 0 or `rule.scale` (see the module doc for the bits used).
    pub fn fill(&mut self, out: &mut [f32], rule: DropoutRule) {
        let (t, s) = (rule.threshold, rule.scale);
        if t == 0 {
            out.fill(s);
            return;
        }
        if t >= 65536 {
            out.fill(0.0);
            return;
        }
        let n = out.len();
        if self.bytes.len() < n {
            self.bytes.resize(n, 0);
        }
        let bytes = &mut self.bytes[..n];
        self.rng.fill_bytes(bytes);
        let (hi, lo) = ((t >> 8) as u8, (t & 0xff) as u8);
        if lo == 0 {
            // Dropped iff b < hi (hi >= 1 here since 0 < t): no ties to resolve.
            expand(out, bytes, hi - 1, s);
            return;
        }
        // b > hi: kept; b < hi: dropped; b == hi: decided by a second byte below.
        expand(out, bytes, hi, s);
        resolve_ties(&mut self.rng, out, bytes, hi, lo, s);
    }
}

/// For every `bytes[i] == hi` in increasing i: draw a second byte `c`, keep (`out[i] = s`) when
/// `c >= lo`. Ties are rare (1/256), so finding them is the cost: AVX2 compares 32 bytes at once
/// where the CPU has it, else a SWAR zero-byte test on 8-byte words.
fn resolve_ties(rng: &mut ChaCha8Rng, out: &mut [f32], bytes: &[u8], hi: u8, lo: u8, s: f32) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        unsafe { resolve_ties_avx2(rng, out, bytes, hi, lo, s) };
        return;
    }
    resolve_ties_any(rng, out, bytes, hi, lo, s);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn resolve_ties_avx2(
    rng: &mut ChaCha8Rng,
    out: &mut [f32],
    bytes: &[u8],
    hi: u8,
    lo: u8,
    s: f32,
) {
    use std::arch::x86_64::_mm256_set1_epi8;
    use std::arch::x86_64::{__m256i, _mm256_cmpeq_epi8, _mm256_loadu_si256, _mm256_movemask_epi8};
    let pattern = _mm256_set1_epi8(hi as i8);
    let chunks = bytes.chunks_exact(32);
    let tail = bytes.len() - chunks.remainder().len();
    for (k, c) in chunks.enumerate() {
        // SAFETY: `c` holds 32 readable bytes; the unaligned load has no alignment requirement.
        let x = unsafe { _mm256_loadu_si256(c.as_ptr().cast::<__m256i>()) };
        let mut ties = _mm256_movemask_epi8(_mm256_cmpeq_epi8(x, pattern)) as u32;
        while ties != 0 {
            let i = ties.trailing_zeros() as usize;
            ties &= ties - 1;
            if (rng.next_u32() as u8) >= lo {
                out[32 * k + i] = s;
            }
        }
    }
    resolve_ties_any(rng, &mut out[tail..], &bytes[tail..], hi, lo, s);
}

fn resolve_ties_any(rng: &mut ChaCha8Rng, out: &mut [f32], bytes: &[u8], hi: u8, lo: u8, s: f32) {
    const ONES: u64 = 0x0101_0101_0101_0101;
    const HIGHS: u64 = 0x8080_8080_8080_8080;
    let pattern = ONES * hi as u64;
    let words = bytes.chunks_exact(8);
    let tail = bytes.len() - words.remainder().len();
    for (w, c) in words.enumerate() {
        let mut le = [0u8; 8];
        le.copy_from_slice(c);
        let x = u64::from_le_bytes(le) ^ pattern;
        // Non-zero iff some byte of x is zero, i.e. some byte of c equals hi.
        if x.wrapping_sub(ONES) & !x & HIGHS != 0 {
            for (i, b) in c.iter().enumerate() {
                if *b == hi && (rng.next_u32() as u8) >= lo {
                    out[8 * w + i] = s;
                }
            }
        }
    }
    for (i, b) in bytes[tail..].iter().enumerate() {
        if *b == hi && (rng.next_u32() as u8) >= lo {
            out[tail + i] = s;
        }
    }
}

/// `out[i] = if bytes[i] > gt { s } else { 0 }`, with AVX2 where the CPU has it (about 5x
/// faster than the SSE2 baseline the crate is compiled for).
fn expand(out: &mut [f32], bytes: &[u8], gt: u8, s: f32) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above; the body is safe code.
        unsafe { expand_avx2(out, bytes, gt, s) };
        return;
    }
    expand_any(out, bytes, gt, s);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn expand_avx2(out: &mut [f32], bytes: &[u8], gt: u8, s: f32) {
    expand_any(out, bytes, gt, s);
}

#[inline(always)]
fn expand_any(out: &mut [f32], bytes: &[u8], gt: u8, s: f32) {
    for (o, b) in out.iter_mut().zip(bytes) {
        *o = if *b > gt { s } else { 0.0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rule_values() {
        let r = DropoutRule::new(0.1);
        assert_eq!(r.threshold, 6554);
        assert!((r.effective_p() - 0.1).abs() < 1e-5);
        assert!((r.scale - 1.0 / 0.9).abs() < 1e-7);
        assert_eq!(DropoutRule::new(0.0).threshold, 0);
        assert_eq!(DropoutRule::new(f64::NAN).threshold, 0);
    }

    #[test]
    fn masks_have_the_right_values_and_rate() {
        let mut s = MaskSampler::new(3);
        let rule = DropoutRule::new(0.25);
        let mut m = vec![0.0f32; 100_003];
        s.fill(&mut m, rule);
        assert!(m.iter().all(|v| *v == 0.0 || *v == rule.scale));
        let dropped = m.iter().filter(|v| **v == 0.0).count() as f64 / m.len() as f64;
        assert!((dropped - 0.25).abs() < 0.01, "{dropped}");
        // mean is ~1: inverted dropout keeps the expectation
        let mean: f64 = m.iter().map(|v| *v as f64).sum::<f64>() / m.len() as f64;
        assert!((mean - 1.0).abs() < 0.02, "{mean}");
    }

    #[test]
    fn byte_scheme_matches_the_16_bit_probability() {
        // p = 0.1: t = 6554 = 25 * 256 + 154, so ties (b == 25) are resolved by a second byte.
        let rule = DropoutRule::new(0.1);
        assert_eq!((rule.threshold >> 8, rule.threshold & 0xff), (25, 154));
        let mut s = MaskSampler::new(11);
        let mut m = vec![0.0f32; 1 << 21];
        s.fill(&mut m, rule);
        let dropped = m.iter().filter(|v| **v == 0.0).count() as f64 / m.len() as f64;
        let sigma = (0.1f64 * 0.9 / m.len() as f64).sqrt();
        assert!(
            (dropped - rule.effective_p()).abs() < 5.0 * sigma,
            "{dropped}"
        );
        // p = 0.5 exactly: t = 32768, no ties.
        s.fill(&mut m, DropoutRule::new(0.5));
        let dropped = m.iter().filter(|v| **v == 0.0).count() as f64 / m.len() as f64;
        assert!((dropped - 0.5).abs() < 0.002, "{dropped}");
        let mut all = vec![1.0f32; 9];
        s.fill(&mut all, DropoutRule::new(1.0));
        assert!(all.iter().all(|v| *v == 0.0));
    }

    /// The byte scheme written naively, value by value.
    fn naive(seed: u64, n: usize, rule: DropoutRule) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut bytes = vec![0u8; n];
        rng.fill_bytes(&mut bytes);
        let (hi, lo) = ((rule.threshold >> 8) as u8, (rule.threshold & 0xff) as u8);
        bytes
            .iter()
            .map(|&b| {
                let keep = b > hi || (b == hi && (lo == 0 || (rng.next_u32() as u8) >= lo));
                if keep {
                    rule.scale
                } else {
                    0.0
                }
            })
            .collect()
    }

    #[test]
    fn portable_tie_scan_equals_the_dispatched_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut bytes = vec![0u8; 10_001];
        rng.fill_bytes(&mut bytes);
        let (mut a, mut b) = (vec![0.0f32; bytes.len()], vec![0.0f32; bytes.len()]);
        let (mut ra, mut rb) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
        resolve_ties(&mut ra, &mut a, &bytes, 25, 154, 2.0);
        resolve_ties_any(&mut rb, &mut b, &bytes, 25, 154, 2.0);
        assert_eq!(a, b);
        assert!(a.contains(&2.0));
        assert_eq!(ra.next_u64(), rb.next_u64());
    }

    #[test]
    fn fast_path_equals_the_naive_scheme() {
        for (n, p) in [
            (1usize, 0.1),
            (7, 0.3),
            (4099, 0.1),
            (20_000, 0.37),
            (513, 0.5),
        ] {
            let mut s = MaskSampler::new(5);
            let mut m = vec![0.0f32; n];
            s.fill(&mut m, DropoutRule::new(p));
            assert_eq!(m, naive(5, n, DropoutRule::new(p)), "n={n} p={p}");
        }
    }

    #[test]
    fn zero_p_is_all_ones_and_draws_nothing() {
        let mut a = MaskSampler::new(9);
        let mut m = vec![0.0f32; 17];
        a.fill(&mut m, DropoutRule::new(0.0));
        assert!(m.iter().all(|v| *v == 1.0));
        let mut b = MaskSampler::new(9);
        assert_eq!(a.rng.next_u64(), b.rng.next_u64());
    }

    #[test]
    fn seeded_streams_repeat() {
        let rule = DropoutRule::new(0.5);
        let (mut a, mut b) = (MaskSampler::new(1), MaskSampler::new(1));
        let (mut x, mut y) = (vec![0.0f32; 37], vec![0.0f32; 37]);
        a.fill(&mut x, rule);
        b.fill(&mut y, rule);
        assert_eq!(x, y);
        a.fill(&mut x, rule);
        assert_ne!(x, y);
        a.reset();
        a.fill(&mut x, rule);
        assert_eq!(x, y);
        let mut c = MaskSampler::new(2);
        c.fill(&mut y, rule);
        assert_ne!(x, y);
    }
}
