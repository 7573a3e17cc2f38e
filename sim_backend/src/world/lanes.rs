//! `L`: one f32 per sample of a block, with element-wise arithmetic written as fixed-length loops that the
//! compiler turns into SIMD (SSE2 by default, AVX2/AVX-512 when the rollout is dispatched to those). No fast-math:
//! every operation is an IEEE operation in a fixed order, so results are bit-identical on every code path.

// Index loops over 0..LANES are what the vectoriser wants to see; V3's add/sub are plain inherent helpers.
#![allow(clippy::needless_range_loop, clippy::should_implement_trait)]

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Samples per block (lanes of the structure-of-arrays layout).
pub const LANES: usize = 16;

/// One value per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct L(pub [f32; LANES]);

impl L {
    /// Every lane `x`.
    #[inline(always)]
    pub const fn splat(x: f32) -> L {
        L([x; LANES])
    }

    /// Lane-wise minimum (inputs are never NaN on the hot path).
    #[inline(always)]
    pub fn min(self, o: L) -> L {
        self.lt_select(o, self, o)
    }

    /// Lane-wise maximum.
    #[inline(always)]
    pub fn max(self, o: L) -> L {
        o.lt_select(self, self, o)
    }

    /// Clamp to `[lo, hi]`.
    #[inline(always)]
    pub fn clamp(self, lo: f32, hi: f32) -> L {
        self.max(L::splat(lo)).min(L::splat(hi))
    }

    /// Lane-wise square root.
    #[inline(always)]
    pub fn sqrt(self) -> L {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            r[i] = self.0[i].sqrt();
        }
        L(r)
    }

    /// Lane-wise absolute value.
    #[inline(always)]
    pub fn abs(self) -> L {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            r[i] = f32::from_bits(self.0[i].to_bits() & 0x7fff_ffff);
        }
        L(r)
    }

    /// `if self < o { x } else { y }` per lane, as a bit mask blend (the form the vectoriser keeps in vector
    /// registers; per-lane `if` was scalarised).
    #[inline(always)]
    pub fn lt_select(self, o: L, x: L, y: L) -> L {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            let m = 0u32.wrapping_sub((self.0[i] < o.0[i]) as u32);
            r[i] = f32::from_bits((x.0[i].to_bits() & m) | (y.0[i].to_bits() & !m));
        }
        L(r)
    }

    /// `if self > o { x } else { y }` per lane.
    #[inline(always)]
    pub fn gt_select(self, o: L, x: L, y: L) -> L {
        o.lt_select(self, x, y)
    }
}

macro_rules! binop {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for L {
            type Output = L;
            #[inline(always)]
            fn $f(self, o: L) -> L {
                let mut r = [0.0; LANES];
                for i in 0..LANES {
                    r[i] = self.0[i] $op o.0[i];
                }
                L(r)
            }
        }
        impl $tr<f32> for L {
            type Output = L;
            #[inline(always)]
            fn $f(self, o: f32) -> L {
                let mut r = [0.0; LANES];
                for i in 0..LANES {
                    r[i] = self.0[i] $op o;
                }
                L(r)
            }
        }
    };
}
binop!(Add, add, +);
binop!(Sub, sub, -);
binop!(Mul, mul, *);
binop!(Div, div, /);

impl Neg for L {
    type Output = L;
    #[inline(always)]
    fn neg(self) -> L {
        self * -1.0
    }
}

/// A 3-vector per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct V3 {
    /// x per lane
    pub x: L,
    /// y per lane
    pub y: L,
    /// z per lane
    pub z: L,
}

impl V3 {
    /// The same vector in every lane.
    #[inline(always)]
    pub fn splat(v: [f32; 3]) -> V3 {
        V3 {
            x: L::splat(v[0]),
            y: L::splat(v[1]),
            z: L::splat(v[2]),
        }
    }
    /// Dot product.
    #[inline(always)]
    pub fn dot(self, o: V3) -> L {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    /// `self + o * s`.
    #[inline(always)]
    pub fn add_scaled(self, o: V3, s: L) -> V3 {
        V3 {
            x: self.x + o.x * s,
            y: self.y + o.y * s,
            z: self.z + o.z * s,
        }
    }
    /// Difference.
    #[inline(always)]
    pub fn sub(self, o: V3) -> V3 {
        V3 {
            x: self.x - o.x,
            y: self.y - o.y,
            z: self.z - o.z,
        }
    }
    /// Sum.
    #[inline(always)]
    pub fn add(self, o: V3) -> V3 {
        V3 {
            x: self.x + o.x,
            y: self.y + o.y,
            z: self.z + o.z,
        }
    }
    /// Difference with a constant vector.
    #[inline(always)]
    pub fn sub_c(self, c: [f32; 3]) -> V3 {
        V3 {
            x: self.x - c[0],
            y: self.y - c[1],
            z: self.z - c[2],
        }
    }
    /// Dot with a constant vector.
    #[inline(always)]
    pub fn dot_c(self, c: [f32; 3]) -> L {
        self.x * c[0] + self.y * c[1] + self.z * c[2]
    }
}

/// Rotation (3 columns) and translation per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// Columns of the rotation matrix.
    pub c: [V3; 3],
    /// Translation, m.
    pub p: V3,
}

impl Frame {
    /// The same transform in every lane, from a row-major rotation and a translation.
    pub fn splat(rot: [[f32; 3]; 3], p: [f32; 3]) -> Frame {
        let col = |j: usize| V3::splat([rot[0][j], rot[1][j], rot[2][j]]);
        Frame {
            c: [col(0), col(1), col(2)],
            p: V3::splat(p),
        }
    }
    /// `R · v` for a constant vector.
    #[inline(always)]
    pub fn rot_c(&self, v: [f32; 3]) -> V3 {
        V3 {
            x: self.c[0].x * v[0] + self.c[1].x * v[1] + self.c[2].x * v[2],
            y: self.c[0].y * v[0] + self.c[1].y * v[1] + self.c[2].y * v[2],
            z: self.c[0].z * v[0] + self.c[1].z * v[1] + self.c[2].z * v[2],
        }
    }
    /// `R · v + p` for a constant point.
    #[inline(always)]
    pub fn point_c(&self, v: [f32; 3]) -> V3 {
        self.rot_c(v).add(self.p)
    }
    /// `self · (rot, p)` for a constant transform (row-major rotation).
    #[inline(always)]
    pub fn mul_c(&self, rot: &[[f32; 3]; 3], p: [f32; 3]) -> Frame {
        let col = |j: usize| self.rot_c([rot[0][j], rot[1][j], rot[2][j]]);
        Frame {
            c: [col(0), col(1), col(2)],
            p: self.point_c(p),
        }
    }
}

/// sin and cos per lane for |x| < ~1e5 rad: Cody–Waite reduction by π/2 and the Cephes minimax polynomials on
/// [−π/4, π/4]; error ≤ 2 ulp-ish (far below the f32 kinematics' own rounding).
#[inline(always)]
pub fn sincos(x: L) -> (L, L) {
    const MAGIC: f32 = 12582912.0; // 1.5 · 2^23: adding it rounds to an integer kept in the low mantissa bits
    const TWO_OVER_PI: f32 = std::f32::consts::FRAC_2_PI;
    const C1: f32 = 1.570_312_5;
    const C2: f32 = 4.837_513e-4;
    const C3: f32 = 7.549_79e-8;
    let mut s = [0.0; LANES];
    let mut c = [0.0; LANES];
    for i in 0..LANES {
        let y = x.0[i] * TWO_OVER_PI + MAGIC;
        let k = y.to_bits();
        let kf = y - MAGIC;
        let r = ((x.0[i] - kf * C1) - kf * C2) - kf * C3;
        let z = r * r;
        let sp = r + r * z * (-1.666_665_5e-1 + z * (8.332_161e-3 + z * -1.951_529_6e-4));
        let cp =
            1.0 - 0.5 * z + z * z * (4.166_664_6e-2 + z * (-1.388_731_6e-3 + z * 2.443_315_7e-5));
        let swap = k & 1 != 0;
        let (mut sv, mut cv) = if swap { (cp, sp) } else { (sp, cp) };
        if k & 2 != 0 {
            sv = -sv;
        }
        if (k.wrapping_add(1)) & 2 != 0 {
            cv = -cv;
        }
        s[i] = sv;
        c[i] = cv;
    }
    (L(s), L(c))
}

/// A computation to run with the widest SIMD instruction set of this CPU (see [`dispatch`]). Implement `run` with
/// `#[inline(always)]` and keep the hot code `#[inline(always)]` too: only what is inlined into the dispatched
/// function is compiled for the wider instruction set.
pub trait SimdKernel {
    /// What the computation returns.
    type Output;
    /// The computation.
    fn run(self) -> Self::Output;
}

/// Runs `k` compiled for AVX-512F (or AVX2, or the baseline) as detected at run time, like the rollout. No FMA
/// contraction or fast-math happens on any path, so the result is bit-identical whichever path runs.
#[inline]
pub fn dispatch<K: SimdKernel>(k: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512F (and with it AVX2) was detected at run time on this CPU.
            return unsafe { run_avx512(k) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 was detected at run time on this CPU.
            return unsafe { run_avx2(k) };
        }
    }
    k.run()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
fn run_avx512<K: SimdKernel>(k: K) -> K::Output {
    k.run()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_avx2<K: SimdKernel>(k: K) -> K::Output {
    k.run()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sincos_matches_std() {
        let mut worst = 0.0f64;
        for i in 0..200_000 {
            let x = -20.0 + 40.0 * (i as f32) / 200_000.0;
            let (s, c) = sincos(L::splat(x));
            let xd = x as f64;
            worst = worst
                .max((s.0[3] as f64 - xd.sin()).abs())
                .max((c.0[5] as f64 - xd.cos()).abs());
        }
        assert!(worst < 3e-7, "worst error {worst}");
    }
}
