//! `exp` for the search's softmaxes (every argument `x - max <= 0`), four at a time where the
//! CPU has AVX2 and FMA, with the same bits in plain code elsewhere.
//!
//! A planning step calls `exp` millions of times (the log-probabilities of the sampled tokens,
//! the cdf filter's softmax, the reward and value moments, the sampler's probabilities); libm's
//! scalar `exp` was about a tenth of a hopper step. This one is Cody and Waite's reduction
//! `x = n ln 2 + r` and a degree-13 Taylor polynomial for `exp(r)` on `|r| <= ln 2 / 2`, every
//! step a fused multiply-add: within 2 ulp of libm's `exp` (tested). Below -708, where the
//! result leaves the normal range, it is libm's `exp` (0 below -746 without the call).

/// Below this the result is subnormal: libm computes it.
const NORMAL_LO: f64 = -708.0;
/// Below this `exp` is exactly 0 in `f64` (libm's is 0 from -745.1332 down).
const ZERO_BELOW: f64 = -746.0;
const LOG2E: f64 = std::f64::consts::LOG2_E;
/// `ln 2` in two parts (fdlibm's `ln2HI`, `ln2LO`): `n ln2_hi` is exact for `|n| < 2^11`.
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// `1 / k!` for `k = 13, 12, ..., 2`, Horner's order.
const INV_FACT: [f64; 12] = [
    1.0 / 6_227_020_800.0,
    1.0 / 479_001_600.0,
    1.0 / 39_916_800.0,
    1.0 / 3_628_800.0,
    1.0 / 362_880.0,
    1.0 / 40_320.0,
    1.0 / 5_040.0,
    1.0 / 720.0,
    1.0 / 120.0,
    1.0 / 24.0,
    1.0 / 6.0,
    0.5,
];

/// `exp(x)` for `x <= 0`. (Always inlined, so that inside the AVX2/FMA loop its `mul_add`s are
/// instructions rather than the software routine.)
#[inline(always)]
pub(crate) fn exp(x: f64) -> f64 {
    if x < NORMAL_LO {
        return if x < ZERO_BELOW { 0.0 } else { x.exp() };
    }
    let n = x.mul_add(LOG2E, 0.5).floor();
    let r = (-n).mul_add(LN2_HI, x);
    let r = (-n).mul_add(LN2_LO, r);
    let mut p = INV_FACT[0];
    for c in &INV_FACT[1..] {
        p = p.mul_add(r, *c);
    }
    let p = p.mul_add(r, 1.0);
    let p = p.mul_add(r, 1.0);
    p * f64::from_bits(((n as i64 + 1023) as u64) << 52)
}

/// `xs[i] = exp(xs[i])` for every `i`, the same bits as [`exp`] one by one.
pub(crate) fn exp_in_place(xs: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has both features, checked just above.
        return unsafe { wide::exp_in_place(xs) };
    }
    xs.iter_mut().for_each(|x| *x = exp(*x));
}

#[cfg(target_arch = "x86_64")]
mod wide {
    use super::{INV_FACT, LN2_HI, LN2_LO, LOG2E, NORMAL_LO};
    use std::arch::x86_64::*;

    /// [`super::exp_in_place`] four at a time: [`super::exp`]'s steps on four lanes, and
    /// [`super::exp`] itself for groups with an argument below the normal range and the tail.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn exp_in_place(xs: &mut [f64]) {
        let mut chunks = xs.chunks_exact_mut(4);
        for c in &mut chunks {
            // SAFETY: `c` holds four f64 (unaligned loads and stores), and the features are on.
            unsafe {
                let x = _mm256_loadu_pd(c.as_ptr());
                let low = _mm256_cmp_pd::<_CMP_NGE_UQ>(x, _mm256_set1_pd(NORMAL_LO));
                if _mm256_movemask_pd(low) != 0 {
                    c.iter_mut().for_each(|v| *v = super::exp(*v));
                    continue;
                }
                _mm256_storeu_pd(c.as_mut_ptr(), exp4(x));
            }
        }
        chunks
            .into_remainder()
            .iter_mut()
            .for_each(|v| *v = super::exp(*v));
    }

    #[inline(always)]
    unsafe fn exp4(x: __m256d) -> __m256d {
        let n = _mm256_floor_pd(_mm256_fmadd_pd(
            x,
            _mm256_set1_pd(LOG2E),
            _mm256_set1_pd(0.5),
        ));
        let neg = _mm256_sub_pd(_mm256_setzero_pd(), n);
        let r = _mm256_fmadd_pd(neg, _mm256_set1_pd(LN2_HI), x);
        let r = _mm256_fmadd_pd(neg, _mm256_set1_pd(LN2_LO), r);
        let mut p = _mm256_set1_pd(INV_FACT[0]);
        for c in &INV_FACT[1..] {
            p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(*c));
        }
        let one = _mm256_set1_pd(1.0);
        let p = _mm256_fmadd_pd(p, r, one);
        let p = _mm256_fmadd_pd(p, r, one);
        // 2^n from the integer n (|n| < 2^31): n + 1.5 * 2^52 holds n in its low bits
        let magic = _mm256_set1_pd(6_755_399_441_055_744.0);
        let bits = _mm256_sub_epi64(
            _mm256_castpd_si256(_mm256_add_pd(n, magic)),
            _mm256_castpd_si256(magic),
        );
        let two_n = _mm256_slli_epi64::<52>(_mm256_add_epi64(bits, _mm256_set1_epi64x(1023)));
        _mm256_mul_pd(p, _mm256_castsi256_pd(two_n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_within_two_ulp_of_libm() {
        // Reference: libm's exp (glibc, through std) on a grid of 2 million points in [-746, 0],
        // and exactly 0 where libm's is.
        let mut worst = 0u64;
        for i in 0..=2_000_000u32 {
            let x = -746.0 * f64::from(i) / 2e6;
            let (got, want) = (exp(x), x.exp());
            worst = worst.max(got.to_bits().abs_diff(want.to_bits()));
        }
        assert!(worst <= 2, "{worst} ulp");
        // below -746 the function returns 0 without calling libm, whose exp is 0 there too
        let mut x = ZERO_BELOW;
        while x > -2000.0 {
            assert_eq!(x.exp().to_bits(), 0, "libm's exp({x})");
            assert_eq!(exp(x).to_bits(), 0, "exp({x})");
            x -= 0.013;
        }
        assert_eq!(exp(-1000.0), 0.0);
        assert_eq!(exp(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn four_at_a_time_gives_the_bits_of_one_at_a_time() {
        // Reference: the plain function, element by element, on arguments across the whole
        // range, subnormal results and a tail included.
        let xs: Vec<f64> = (0..1003).map(|i| -750.0 * f64::from(i) / 1002.0).collect();
        let mut got = xs.clone();
        exp_in_place(&mut got);
        for (x, g) in xs.iter().zip(&got) {
            assert_eq!(g.to_bits(), exp(*x).to_bits(), "exp({x})");
        }
    }
}
