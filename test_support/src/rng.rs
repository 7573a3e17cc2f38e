//! The tests' deterministic noise: a 64-bit linear congruential generator (Knuth's MMIX constants), for inputs
//! that must be the same on every run and need no statistical quality (random poses, trajectories, noisy points).

/// A 64-bit LCG; [`Lcg::unit`] is uniform in [0, 1) with 53 bits.
#[derive(Debug, Clone)]
pub struct Lcg(pub u64);

impl Lcg {
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [`lo`, `hi`).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform in [-1, 1).
    pub fn symmetric(&mut self) -> f64 {
        self.unit() * 2.0 - 1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_sequence_in_range() {
        let (mut a, mut b) = (Lcg(7), Lcg(7));
        for _ in 0..1000 {
            let x = a.unit();
            assert_eq!(x.to_bits(), b.unit().to_bits());
            assert!((0.0..1.0).contains(&x));
        }
        assert!((-1.0..1.0).contains(&a.symmetric()));
        assert!((2.0..3.0).contains(&a.range(2.0, 3.0)));
    }
}
