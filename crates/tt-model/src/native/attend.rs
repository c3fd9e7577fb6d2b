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
            ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]))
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

    fn random(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn scores_and_sums_match_f64_references() {
        // Reference: the same sums in f64, plain loops; the f32 kernels must agree to within a
        // few ulp of the sum's magnitude, for head sizes with and without a tail past 8.
        for hd in [8, 16, 20, 32, 3] {
            let len = 37;
            let stride = hd + 5;
            let q = random(hd, 1);
            let keys = random(len * stride, 2);
            let p = random(len, 3);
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
            let mut acc = random(hd, 4);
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
            let q = random(hd, 5);
            let keys = random(len * stride, 6);
            let p = random(len, 7);
            let mut plain = vec![0.0f32; len];
            scores(&q, &keys, stride, 0.17, &mut plain);
            let mut wide = vec![0.0f32; len];
            wide_scores(&q, &keys, stride, 0.17, &mut wide);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&plain), bits(&wide), "scores, head {hd}, {len} keys");
            let mut plain = random(hd, 8);
            let mut wide = plain.clone();
            accumulate(&p, &keys, stride, &mut plain);
            wide_accumulate(&p, &keys, stride, &mut wide);
            assert_eq!(bits(&plain), bits(&wide), "sums, head {hd}, {len} values");
        }
    }
}
