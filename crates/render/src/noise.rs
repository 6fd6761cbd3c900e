//! Small deterministic random numbers: SplitMix64 and a table-driven Gaussian.
//!
//! The renderer never uses a global or time-seeded generator: every stream is seeded from the
//! config's seed and the position in the work (frame, row), so results do not depend on the
//! order the work is done in.

/// The SplitMix64 finaliser: a bijective 64-bit mix with good avalanche.
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hashes a few words into one seed (order matters).
pub(crate) fn seed_from(words: &[u64]) -> u64 {
    words
        .iter()
        .fold(0x6A09_E667_F3BC_C909, |acc, &w| mix64(acc ^ mix64(w)))
}

/// SplitMix64 (Steele, Lea, Flood 2014): tiny state, passes BigCrush, fast.
#[derive(Debug, Clone)]
pub(crate) struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub(crate) fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix64(self.state)
    }

    /// Uniform in [0, 1) with 53 bits.
    pub(crate) fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// Bits of a random word used per Gaussian sample (5 samples per u64).
pub(crate) const GAUSS_BITS: u32 = 12;
const GAUSS_LEN: usize = 1 << GAUSS_BITS;

/// Standard normal quantiles at the midpoints of `2^GAUSS_BITS` equal-probability bins,
/// rescaled to unit variance: one table lookup per sample instead of logs and square roots.
/// The tails are cut at about ±3.5 sigma, which a sensor simulation does not miss.
#[derive(Debug, Clone)]
pub(crate) struct GaussTable {
    values: Vec<f32>,
}

impl GaussTable {
    pub(crate) fn new() -> Self {
        let raw: Vec<f64> = (0..GAUSS_LEN)
            .map(|k| inverse_normal_cdf((k as f64 + 0.5) / GAUSS_LEN as f64))
            .collect();
        let variance = raw.iter().map(|v| v * v).sum::<f64>() / GAUSS_LEN as f64;
        let scale = 1.0 / variance.sqrt();
        Self {
            values: raw.iter().map(|v| (v * scale) as f32).collect(),
        }
    }

    /// The sample for a `GAUSS_BITS`-bit index (higher bits are ignored).
    #[inline(always)]
    pub(crate) fn get(&self, index: u64) -> f32 {
        self.values[(index as usize) & (GAUSS_LEN - 1)]
    }
}

/// Acklam's rational approximation of the standard normal quantile (relative error < 1.2e-9),
/// for p in (0, 1).
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - P_LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_table_is_standard_normal() {
        let t = GaussTable::new();
        let n = GAUSS_LEN as f64;
        let mean = t.values.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = t.values.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 1e-6, "mean {mean}");
        assert!((var - 1.0).abs() < 1e-5, "variance {var}");
        // Quantiles: about 68.3 % within one sigma.
        let within = t.values.iter().filter(|v| v.abs() < 1.0).count() as f64 / n;
        assert!((within - 0.6827).abs() < 0.01, "{within}");
        assert!((inverse_normal_cdf(0.975) - 1.959_964).abs() < 1e-5);
        assert!((inverse_normal_cdf(0.001) + 3.090_232).abs() < 1e-5);
    }

    #[test]
    fn splitmix_is_uniform_enough() {
        let mut r = SplitMix64::new(7);
        let n = 100_000;
        let mean = (0..n).map(|_| r.next_f64()).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.005, "{mean}");
        assert_ne!(seed_from(&[1, 2]), seed_from(&[2, 1]));
    }
}
