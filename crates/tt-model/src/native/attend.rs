//! The attention's two small products, one row against one run of cached positions at a time:
//! the scores `q . k_j` and the weighted sum `sum_j p_j v_j`.
//!
//! Each sum runs in a fixed order written out below, with fused multiply-adds: AVX2 and FMA
//! instructions where the CPU has them ([`fma`]), and the exact software `mul_add` in the
//! same order elsewhere, so the bits are the same on every CPU. A row's result depends only on
//! its own inputs, never on which rows share a segment or which thread computes it. (The
//! attention ran as `matrixmultiply` products per shared segment before: its packing of each
//! segment's keys and queries cost more than the products at these sizes.)

/// Lanes of a partial sum.
const LANES: usize = 8;

/// `scale * (q . k_j)` into `out[j]` for every `j < out.len()`, where key `j` is
/// `keys[j * stride..][..q.len()]`.
///
/// Order, where the head size is a multiple of eight: per lane `l`, the products
/// `q[8c + l] k[8c + l]` summed over `c` in order (the first a plain product, the rest fused),
/// the lanes reduced as `((l0 + l1) + (l2 + l3)) + ((l4 + l5) + (l6 + l7))`, then the scale.
/// Other head sizes: one fused chain over the dimensions in order, then the scale.
#[inline(always)]
pub(crate) fn scores(q: &[f32], keys: &[f32], stride: usize, scale: f32, out: &mut [f32]) {
    let hd = q.len();
    for (j, o) in out.iter_mut().enumerate() {
        let k = &keys[j * stride..][..hd];
        *o = if hd.is_multiple_of(LANES) {
            let mut acc = [0.0f32; LANES];
            for l in 0..LANES {
                acc[l] = q[l] * k[l];
            }
            for (qc, kc) in q.chunks_exact(LANES).zip(k.chunks_exact(LANES)).skip(1) {
                for l in 0..LANES {
                    acc[l] = qc[l].mul_add(kc[l], acc[l]);
                }
            }
            reduce(acc)
        } else {
            q.iter().zip(k).fold(0.0f32, |s, (&a, &b)| a.mul_add(b, s))
        } * scale;
    }
}

/// `out += sum_j p[j] v_j`, where value `j` is `values[j * stride..][..out.len()]`: every output
/// element a chain of fused multiply-adds over `j` in order.
#[inline(always)]
pub(crate) fn accumulate(p: &[f32], values: &[f32], stride: usize, out: &mut [f32]) {
    let hd = out.len();
    for (j, &w) in p.iter().enumerate() {
        let v = &values[j * stride..][..hd];
        for (o, &x) in out.iter_mut().zip(v) {
            *o = w.mul_add(x, *o);
        }
    }
}

/// Below this `exp` is under `f32`'s smallest normal number and is taken as 0.
const EXP_LO: f32 = -87.336_54;
const LOG2E: f32 = std::f32::consts::LOG2_E;
/// `ln 2` in two parts, so that `x - m ln 2` stays exact for the exponents here.
const LN2_HI: f32 = -0.693_359_4;
const LN2_LO: f32 = 2.121_944_4e-4;
/// The Cephes polynomial for `exp` on `[-ln 2 / 2, ln 2 / 2]`, as Eigen evaluates it (its last
/// coefficient, 0.50000001201, is 0.5 in `f32`).
const EXP_P: [f32; 6] = [
    1.987_569_1e-4,
    1.398_2e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    1.666_666_5e-1,
    0.5,
];

/// `exp(x)` for the softmax's `x <= 0`: `2^m exp(r)` with `m = floor(x log2 e + 1/2)` and
/// Cephes' polynomial for `exp(r)` (Eigen's `pexp`), every step a fused multiply-add; 0 below
/// [`EXP_LO`]. Within 2 ulp of libm's `expf` (tested below). [`fma`] has the same steps.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    if x.is_nan() || x < EXP_LO {
        return 0.0;
    }
    let m = x.mul_add(LOG2E, 0.5).floor();
    let r = m.mul_add(LN2_HI, x);
    let r = m.mul_add(LN2_LO, r);
    let (r2, r3) = (r * r, r * r * r);
    let y = EXP_P[0].mul_add(r, EXP_P[1]);
    let y1 = EXP_P[3].mul_add(r, EXP_P[4]);
    let y2 = r + 1.0;
    let y = y.mul_add(r, EXP_P[2]);
    let y1 = y1.mul_add(r, EXP_P[5]);
    let y = y.mul_add(r3, y1);
    let y = y.mul_add(r2, y2);
    y * f32::from_bits(((m as i32 + 127) as u32) << 23)
}

/// TT's masked softmax of one row of scores, in place: positions whose `mask` is 0 get
/// probability 0 and take no part. The sum runs in eight lanes (position `j` in lane `j % 8`),
/// reduced as in [`scores`].
#[inline(always)]
pub(crate) fn softmax(row: &mut [f32], mask: &[f32]) {
    let max = row.iter().zip(mask).fold(
        f32::NEG_INFINITY,
        |a, (&x, &m)| if m != 0.0 { a.max(x) } else { a },
    );
    let mut acc = [0.0f32; LANES];
    for (j, (x, &m)) in row.iter_mut().zip(mask).enumerate() {
        *x = if m != 0.0 {
            exp_nonpositive(*x - max)
        } else {
            0.0
        };
        acc[j % LANES] += *x;
    }
    let inv = 1.0 / reduce(acc);
    row.iter_mut().for_each(|v| *v *= inv);
}

/// `((l0 + l1) + (l2 + l3)) + ((l4 + l5) + (l6 + l7))`.
#[inline(always)]
fn reduce(l: [f32; LANES]) -> f32 {
    ((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7]))
}

/// Whether the CPU has AVX2 and FMA, for [`fma`]'s kernels.
#[cfg(target_arch = "x86_64")]
pub(crate) fn fma_available() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// [`scores`] and [`accumulate`] in AVX2 and FMA instructions, with the same bits: eight keys'
/// lane sums at a time reduced together, and every output chunk of a value sum in a register.
/// Callers must have checked [`fma_available`].
#[cfg(target_arch = "x86_64")]
pub(crate) mod fma {
    use super::LANES;
    use std::arch::x86_64::*;

    /// A key's eight lane sums (the first chunk a plain product, then fused).
    #[inline(always)]
    unsafe fn lane_sums(q: &[f32], k: *const f32) -> __m256 {
        let mut acc = _mm256_mul_ps(_mm256_loadu_ps(q.as_ptr()), _mm256_loadu_ps(k));
        for c in (LANES..q.len()).step_by(LANES) {
            acc = _mm256_fmadd_ps(
                _mm256_loadu_ps(q.as_ptr().add(c)),
                _mm256_loadu_ps(k.add(c)),
                acc,
            );
        }
        acc
    }

    /// [`super::scores`].
    ///
    /// # Safety
    /// AVX2 and FMA must be available.
    #[inline(always)]
    pub(crate) unsafe fn scores(
        q: &[f32],
        keys: &[f32],
        stride: usize,
        scale: f32,
        out: &mut [f32],
    ) {
        let hd = q.len();
        if !hd.is_multiple_of(LANES) {
            return super::scores(q, keys, stride, scale, out);
        }
        let n = out.len();
        assert!(
            n == 0 || keys.len() >= (n - 1) * stride + hd,
            "keys cover the scores"
        );
        let k = keys.as_ptr();
        let sc = _mm256_set1_ps(scale);
        let mut j = 0;
        while j + LANES <= n {
            let a: [__m256; LANES] = std::array::from_fn(|i| lane_sums(q, k.add((j + i) * stride)));
            let t0 = _mm256_hadd_ps(a[0], a[1]);
            let t1 = _mm256_hadd_ps(a[2], a[3]);
            let t2 = _mm256_hadd_ps(a[4], a[5]);
            let t3 = _mm256_hadd_ps(a[6], a[7]);
            let u0 = _mm256_hadd_ps(t0, t1);
            let u1 = _mm256_hadd_ps(t2, t3);
            let lo = _mm256_permute2f128_ps(u0, u1, 0x20);
            let hi = _mm256_permute2f128_ps(u0, u1, 0x31);
            let s = _mm256_mul_ps(_mm256_add_ps(lo, hi), sc);
            _mm256_storeu_ps(out.as_mut_ptr().add(j), s);
            j += LANES;
        }
        while j < n {
            let a = lane_sums(q, k.add(j * stride));
            let t = _mm256_hadd_ps(a, a);
            let u = _mm256_hadd_ps(t, t);
            let s = _mm_add_ss(_mm256_castps256_ps128(u), _mm256_extractf128_ps(u, 1));
            out[j] = _mm_cvtss_f32(s) * scale;
            j += 1;
        }
    }

    /// [`super::exp_nonpositive`] on eight lanes, step for step.
    #[inline(always)]
    unsafe fn exp_nonpositive(x: __m256) -> __m256 {
        use super::{EXP_LO, EXP_P, LN2_HI, LN2_LO, LOG2E};
        let lo = _mm256_set1_ps(EXP_LO);
        let keep = _mm256_cmp_ps::<_CMP_GE_OQ>(x, lo);
        let x = _mm256_max_ps(x, lo);
        let p = |i: usize| _mm256_set1_ps(EXP_P[i]);
        let m = _mm256_floor_ps(_mm256_fmadd_ps(
            x,
            _mm256_set1_ps(LOG2E),
            _mm256_set1_ps(0.5),
        ));
        let r = _mm256_fmadd_ps(m, _mm256_set1_ps(LN2_HI), x);
        let r = _mm256_fmadd_ps(m, _mm256_set1_ps(LN2_LO), r);
        let r2 = _mm256_mul_ps(r, r);
        let r3 = _mm256_mul_ps(r2, r);
        let y = _mm256_fmadd_ps(p(0), r, p(1));
        let y1 = _mm256_fmadd_ps(p(3), r, p(4));
        let y2 = _mm256_add_ps(r, _mm256_set1_ps(1.0));
        let y = _mm256_fmadd_ps(y, r, p(2));
        let y1 = _mm256_fmadd_ps(y1, r, p(5));
        let y = _mm256_fmadd_ps(y, r3, y1);
        let y = _mm256_fmadd_ps(y, r2, y2);
        let e = _mm256_add_epi32(_mm256_cvtps_epi32(m), _mm256_set1_epi32(127));
        let two_m = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(e));
        _mm256_and_ps(_mm256_mul_ps(y, two_m), keep)
    }

    /// [`super::softmax`].
    ///
    /// # Safety
    /// AVX2 and FMA must be available.
    #[inline(always)]
    pub(crate) unsafe fn softmax(row: &mut [f32], mask: &[f32]) {
        let n = row.len();
        assert!(mask.len() >= n, "a mask entry per position");
        let full = n / LANES * LANES;
        let (x, k) = (row.as_mut_ptr(), mask.as_ptr());
        let zero = _mm256_setzero_ps();
        let mut mx = _mm256_set1_ps(f32::NEG_INFINITY);
        for j in (0..full).step_by(LANES) {
            let allowed = _mm256_cmp_ps::<_CMP_NEQ_OQ>(_mm256_loadu_ps(k.add(j)), zero);
            let v = _mm256_blendv_ps(mx, _mm256_loadu_ps(x.add(j)), allowed);
            mx = _mm256_max_ps(mx, v);
        }
        let mut lanes = [0.0f32; LANES];
        _mm256_storeu_ps(lanes.as_mut_ptr(), mx);
        let mut max = lanes.iter().fold(f32::NEG_INFINITY, |a, &v| a.max(v));
        for j in full..n {
            if mask[j] != 0.0 {
                max = max.max(row[j]);
            }
        }
        let mv = _mm256_set1_ps(max);
        let mut acc = zero;
        for j in (0..full).step_by(LANES) {
            let allowed = _mm256_cmp_ps::<_CMP_NEQ_OQ>(_mm256_loadu_ps(k.add(j)), zero);
            let e = exp_nonpositive(_mm256_sub_ps(_mm256_loadu_ps(x.add(j)), mv));
            let e = _mm256_and_ps(e, allowed);
            _mm256_storeu_ps(x.add(j), e);
            acc = _mm256_add_ps(acc, e);
        }
        _mm256_storeu_ps(lanes.as_mut_ptr(), acc);
        for j in full..n {
            row[j] = if mask[j] != 0.0 {
                super::exp_nonpositive(row[j] - max)
            } else {
                0.0
            };
            lanes[j % LANES] += row[j];
        }
        let inv = _mm256_set1_ps(1.0 / super::reduce(lanes));
        for j in (0..full).step_by(LANES) {
            _mm256_storeu_ps(x.add(j), _mm256_mul_ps(_mm256_loadu_ps(x.add(j)), inv));
        }
        let inv = 1.0 / super::reduce(lanes);
        for v in &mut row[full..] {
            *v *= inv;
        }
    }

    /// [`super::accumulate`] with `CH` chunks of eight outputs held in registers.
    #[inline(always)]
    unsafe fn accumulate_in_registers<const CH: usize>(
        p: &[f32],
        values: &[f32],
        stride: usize,
        out: &mut [f32],
    ) {
        let o = out.as_mut_ptr();
        let mut acc: [__m256; CH] = std::array::from_fn(|c| _mm256_loadu_ps(o.add(c * LANES)));
        let v = values.as_ptr();
        for (j, &w) in p.iter().enumerate() {
            let b = _mm256_set1_ps(w);
            let row = v.add(j * stride);
            for (c, a) in acc.iter_mut().enumerate() {
                *a = _mm256_fmadd_ps(b, _mm256_loadu_ps(row.add(c * LANES)), *a);
            }
        }
        for (c, a) in acc.iter().enumerate() {
            _mm256_storeu_ps(o.add(c * LANES), *a);
        }
    }

    /// [`super::accumulate`].
    ///
    /// # Safety
    /// AVX2 and FMA must be available.
    #[inline(always)]
    pub(crate) unsafe fn accumulate(p: &[f32], values: &[f32], stride: usize, out: &mut [f32]) {
        let hd = out.len();
        let n = p.len();
        assert!(
            n == 0 || values.len() >= (n - 1) * stride + hd,
            "values cover the sum"
        );
        match hd {
            8 => accumulate_in_registers::<1>(p, values, stride, out),
            16 => accumulate_in_registers::<2>(p, values, stride, out),
            32 => accumulate_in_registers::<4>(p, values, stride, out),
            64 => accumulate_in_registers::<8>(p, values, stride, out),
            _ => super::accumulate(p, values, stride, out),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::native::uniform;

    #[test]
    fn scores_and_sums_match_f64_references() {
        // Reference: the same sums in f64, plain loops; the f32 kernels must agree to within a
        // few ulp of the sum's magnitude, for head sizes with and without a tail past 8.
        for hd in [8, 16, 20, 32, 3] {
            let len = 37;
            let stride = hd + 5;
            let q = uniform(hd, 1);
            let keys = uniform(len * stride, 2);
            let p = uniform(len, 3);
            let mut out = vec![0.0f32; len];
            scores(&q, &keys, stride, 0.25, &mut out);
            for (j, &o) in out.iter().enumerate() {
                let want: f64 = (0..hd)
                    .map(|d| q[d] as f64 * keys[j * stride + d] as f64)
                    .sum::<f64>()
                    * 0.25;
                assert!(
                    (o as f64 - want).abs() < 1e-6,
                    "hd {hd} key {j}: {o} vs {want}"
                );
            }
            let mut acc = uniform(hd, 4);
            let start = acc.clone();
            accumulate(&p, &keys, stride, &mut acc);
            for d in 0..hd {
                let want = start[d] as f64
                    + (0..len)
                        .map(|j| p[j] as f64 * keys[j * stride + d] as f64)
                        .sum::<f64>();
                assert!((acc[d] as f64 - want).abs() < 1e-5, "hd {hd} dim {d}");
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn fma_scores(q: &[f32], keys: &[f32], stride: usize, scale: f32, out: &mut [f32]) {
        // SAFETY: the caller checked the features.
        unsafe { fma::scores(q, keys, stride, scale, out) }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn fma_accumulate(p: &[f32], values: &[f32], stride: usize, out: &mut [f32]) {
        // SAFETY: the caller checked the features.
        unsafe { fma::accumulate(p, values, stride, out) }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn fma_softmax(row: &mut [f32], mask: &[f32]) {
        // SAFETY: the caller checked the features.
        unsafe { fma::softmax(row, mask) }
    }

    fn wide_softmax(row: &mut [f32], mask: &[f32]) {
        #[cfg(target_arch = "x86_64")]
        if fma_available() {
            // SAFETY: checked just above.
            return unsafe { fma_softmax(row, mask) };
        }
        softmax(row, mask)
    }

    fn wide_scores(q: &[f32], keys: &[f32], stride: usize, scale: f32, out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if fma_available() {
            // SAFETY: checked just above.
            return unsafe { fma_scores(q, keys, stride, scale, out) };
        }
        scores(q, keys, stride, scale, out)
    }

    fn wide_accumulate(p: &[f32], values: &[f32], stride: usize, out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if fma_available() {
            // SAFETY: checked just above.
            return unsafe { fma_accumulate(p, values, stride, out) };
        }
        accumulate(p, values, stride, out)
    }

    #[test]
    fn exp_is_within_two_ulp_of_libm() {
        // Reference: libm's expf (a port of FreeBSD's msun) on every 997th f32 in [-87.3, 0).
        let mut worst = 0u32;
        let mut x = -f32::from_bits(1);
        while x > EXP_LO {
            let (got, want) = (exp_nonpositive(x), libm::expf(x));
            worst = worst.max(got.to_bits().abs_diff(want.to_bits()));
            x = f32::from_bits(x.to_bits() + 997);
        }
        println!("exp: {worst} ulp at most");
        assert!(worst <= 2, "{worst} ulp");
        assert_eq!(exp_nonpositive(-100.0), 0.0);
        assert_eq!(exp_nonpositive(f32::NEG_INFINITY), 0.0);
    }

    #[test]
    fn softmax_matches_an_f64_softmax() {
        // Reference: the masked softmax in f64 with std's exp.
        let x = uniform(45, 9);
        let mask: Vec<f32> = (0..45)
            .map(|j| if j % 6 == 5 { 0.0 } else { 1.0 })
            .collect();
        let mut got: Vec<f32> = x.iter().map(|v| v * 9.0).collect();
        softmax(&mut got, &mask);
        let max = got.len();
        let e: Vec<f64> = (0..max)
            .map(|j| {
                if mask[j] != 0.0 {
                    (x[j] as f64 * 9.0).exp()
                } else {
                    0.0
                }
            })
            .collect();
        let sum: f64 = e.iter().sum();
        for j in 0..max {
            assert!((got[j] as f64 - e[j] / sum).abs() < 1e-6, "position {j}");
        }
    }

    #[test]
    fn the_wide_and_the_plain_code_give_the_same_bits() {
        // Reference: the kernels compiled without target features (software mul_add); the
        // AVX2/FMA build must give identical bits, so numbers do not depend on the CPU.
        for (hd, len) in [
            (32, 53),
            (32, 1),
            (32, 7),
            (8, 9),
            (16, 16),
            (64, 13),
            (24, 11),
        ] {
            let stride = 3 * hd;
            let q = uniform(hd, 5);
            let keys = uniform(len * stride, 6);
            let p = uniform(len, 7);
            let mut plain = vec![0.0f32; len];
            scores(&q, &keys, stride, 0.17, &mut plain);
            let mut wide = vec![0.0f32; len];
            wide_scores(&q, &keys, stride, 0.17, &mut wide);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&plain), bits(&wide), "scores, head {hd}, {len} keys");
            let mut plain = uniform(hd, 8);
            let mut wide = plain.clone();
            accumulate(&p, &keys, stride, &mut plain);
            wide_accumulate(&p, &keys, stride, &mut wide);
            assert_eq!(bits(&plain), bits(&wide), "sums, head {hd}, {len} values");
            let mask: Vec<f32> = (0..len)
                .map(|j| if j % 4 == 3 { 0.0 } else { 1.0 })
                .collect();
            let mut plain: Vec<f32> = uniform(len, 10).iter().map(|v| v * 30.0).collect();
            let mut wide = plain.clone();
            softmax(&mut plain, &mask);
            wide_softmax(&mut wide, &mask);
            assert_eq!(bits(&plain), bits(&wide), "softmax of {len}");
        }
    }
}
