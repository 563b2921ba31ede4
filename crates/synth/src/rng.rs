//! Deterministic pseudo-random numbers: SplitMix64 streams keyed by (seed, sequence,
//! purpose, index), and stateless hashes for per-pixel and per-voxel noise. Every output
//! byte depends only on the seed and the sequence name, never on thread scheduling: a
//! parallel worker derives its own stream from its key instead of sharing one generator.

/// The SplitMix64 increment (2^64 / golden ratio).
const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// The SplitMix64 output function (a bijective 64-bit mixer).
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One key from several parts; the order of the parts matters.
pub fn key(parts: &[u64]) -> u64 {
    let mut h = 0x5851_F42D_4C95_7F2Du64;
    for &p in parts {
        h = mix64(h.wrapping_add(GOLDEN) ^ mix64(p.wrapping_add(GOLDEN)));
    }
    h
}

/// FNV-1a hash of a string (sequence names become keys with it).
pub fn hash_str(s: &str) -> u64 {
    let mut h = 0xCBF2_9CE4_8422_2325u64;
    for b in s.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

/// A uniform number in [0, 1) from a 64-bit hash.
#[inline]
pub fn unit(h: u64) -> f32 {
    (h >> 40) as f32 * (1.0 / 16_777_216.0)
}

/// A standard normal number from a 64-bit hash (Box-Muller on its two halves).
#[inline]
pub fn gauss(h: u64) -> f32 {
    let u1 = ((h >> 40) as f32 + 0.5) * (1.0 / 16_777_216.0);
    let u2 = ((h & 0xFF_FFFF) as f32) * (1.0 / 16_777_216.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// A SplitMix64 stream.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// The stream of `key` (see [`key`]).
    pub fn new(key: u64) -> Rng {
        Rng {
            state: mix64(key ^ 0x2545_F491_4F6C_DD1D),
        }
    }

    /// The stream of `key(parts)`.
    pub fn derive(parts: &[u64]) -> Rng {
        Rng::new(key(parts))
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN);
        mix64(self.state)
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn f32(&mut self) -> f32 {
        unit(self.next_u64())
    }

    /// Uniform in [lo, hi).
    #[inline]
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }

    /// Uniform integer in 0..n (0 when n is 0).
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }

    /// True with probability `p`.
    #[inline]
    pub fn chance(&mut self, p: f32) -> bool {
        self.f32() < p
    }

    /// Standard normal.
    #[inline]
    pub fn normal(&mut self) -> f32 {
        gauss(self.next_u64())
    }

    /// -1 or +1 with equal probability.
    #[inline]
    pub fn sign(&mut self) -> f32 {
        if self.next_u64() & 1 == 0 { -1.0 } else { 1.0 }
    }

    /// An index drawn with the given non-negative weights (0 if they sum to 0).
    pub fn weighted(&mut self, weights: &[f32]) -> usize {
        let total: f32 = weights.iter().sum();
        let mut x = self.f32() * total;
        for (i, w) in weights.iter().enumerate() {
            if x < *w {
                return i;
            }
            x -= w;
        }
        weights.len().saturating_sub(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_matches_the_reference_sequence() {
        // SplitMix64 seeded with 0 (state += golden, then mix): the published first outputs.
        let mut s = 0u64;
        let mut next = || {
            s = s.wrapping_add(GOLDEN);
            mix64(s)
        };
        assert_eq!(next(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(next(), 0x6E78_9E6A_A1B9_65F4);
    }

    #[test]
    fn streams_are_reproducible_and_keyed() {
        let a: Vec<u64> = {
            let mut r = Rng::derive(&[1, 2, 3]);
            (0..5).map(|_| r.next_u64()).collect()
        };
        let mut r = Rng::derive(&[1, 2, 3]);
        assert_eq!(a, (0..5).map(|_| r.next_u64()).collect::<Vec<_>>());
        let mut other = Rng::derive(&[1, 3, 2]);
        assert_ne!(a[0], other.next_u64(), "key order matters");
        assert_ne!(hash_str("00"), hash_str("01"));
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut r = Rng::new(7);
        let n = 20_000;
        let (mut s, mut s2, mut g, mut g2) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for _ in 0..n {
            let u = f64::from(r.f32());
            assert!((0.0..1.0).contains(&u));
            s += u;
            s2 += u * u;
            let z = f64::from(r.normal());
            g += z;
            g2 += z * z;
        }
        let n = f64::from(n);
        assert!((s / n - 0.5).abs() < 0.01, "uniform mean {}", s / n);
        assert!((s2 / n - s * s / n / n - 1.0 / 12.0).abs() < 0.005);
        assert!(
            (g / n).abs() < 0.03 && (g2 / n - 1.0).abs() < 0.05,
            "normal {} {}",
            g / n,
            g2 / n
        );
        for _ in 0..1000 {
            assert!(r.below(7) < 7);
        }
        assert_eq!(r.below(0), 0);
    }
}
