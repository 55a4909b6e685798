//! A small seeded generator (splitmix64): deterministic across platforms and
//! versions, which the scripted source and the simulator need for
//! reproducible streams. Not for anything cryptographic.

/// splitmix64 (Steele, Lea, Flood 2014): one u64 of state.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// A generator for item `index` of stream `stream` under `seed`, so any
    /// element of a stream can be drawn without drawing those before it.
    pub fn at(seed: u64, stream: u64, index: u64) -> Self {
        SplitMix64::new(
            seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03),
        )
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1): never exactly 0, so `ln` is safe.
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box-Muller).
    pub fn gaussian(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_numbers() {
        let (mut a, mut b) = (SplitMix64::new(5), SplitMix64::new(5));
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        assert_ne!(SplitMix64::at(1, 2, 3).next_u64(), SplitMix64::at(1, 2, 4).next_u64());
    }

    #[test]
    fn distributions_have_the_right_moments() {
        let mut r = SplitMix64::new(42);
        let n = 50_000;
        let (mut s, mut s2, mut u) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let g = r.gaussian();
            s += g;
            s2 += g * g;
            let x = r.range(2.0, 4.0);
            assert!((2.0..4.0).contains(&x));
            u += x;
        }
        let n = f64::from(n);
        assert!((s / n).abs() < 0.02);
        assert!((s2 / n - 1.0).abs() < 0.03);
        assert!((u / n - 3.0).abs() < 0.01);
    }
}
