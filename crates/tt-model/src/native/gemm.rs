//! `x W^T + b` for the model's linear layers, with `W^T` packed once at load into panels of
//! [`PANEL`] columns (`[in][PANEL]` each, the last zero-padded), so that a product packs
//! nothing: six rows of `x` at a time are read in place against a panel held in two vector
//! registers.
//!
//! Every output is one fused chain over the inner dimension in order, starting from 0, and then
//! the bias is added: AVX2 and FMA instructions where the CPU has them, the exact software
//! `mul_add` in the same order elsewhere, so the bits are the same on every CPU (a unit test
//! compares the two). (The layers ran as `matrixmultiply` products before, which packed both
//! operands on every call: a tenth of a hopper planning step at these 64-wide sizes.)

use ndarray::Array2;
use std::mem::MaybeUninit;

/// Columns per panel: two registers of eight.
pub(crate) const PANEL: usize = 16;
/// Rows computed together.
const ROWS: usize = 6;

/// `W^T` (`[in, out]`) in panels.
pub(crate) struct Panels {
    pub inner: usize,
    pub outputs: usize,
    data: Vec<f32>,
}

impl Panels {
    /// Packs `weight_t` (`[in, out]`).
    pub fn pack(weight_t: &Array2<f32>) -> Self {
        let (inner, outputs) = weight_t.dim();
        let n_panels = outputs.div_ceil(PANEL);
        let mut data = vec![0.0f32; n_panels * inner * PANEL];
        for p in 0..n_panels {
            for k in 0..inner {
                for c in 0..PANEL.min(outputs - p * PANEL) {
                    data[(p * inner + k) * PANEL + c] = weight_t[[k, p * PANEL + c]];
                }
            }
        }
        Self {
            inner,
            outputs,
            data,
        }
    }

    fn panel(&self, p: usize) -> &[f32] {
        &self.data[p * self.inner * PANEL..][..self.inner * PANEL]
    }
}

/// [`affine`] into a new `[rows, out]` buffer, which is written without being zeroed first
/// (the zeroing was about 4% of a sampling planning step: docs/model-performance.md).
pub(crate) fn affine_new(x: &[f32], rows: usize, w: &Panels, bias: &[f32], fma: bool) -> Vec<f32> {
    let len = rows * w.outputs;
    let mut y = Vec::with_capacity(len);
    affine(x, rows, w, bias, &mut y.spare_capacity_mut()[..len], fma);
    // SAFETY: `affine` writes every one of the `len` entries (each row of every panel's
    // columns), and the capacity holds them.
    unsafe { y.set_len(len) };
    y
}

/// `y = x W^T + b` for the `rows` rows of `x` (row-major `[rows, in]`), into `y`
/// (`[rows, out]`, every entry written, none read); `fma` for the AVX2/FMA kernel where the
/// CPU has them.
pub(crate) fn affine(
    x: &[f32],
    rows: usize,
    w: &Panels,
    bias: &[f32],
    y: &mut [MaybeUninit<f32>],
    fma: bool,
) {
    assert_eq!(x.len(), rows * w.inner, "x is [rows, in]");
    assert_eq!(y.len(), rows * w.outputs, "y is [rows, out]");
    assert_eq!(bias.len(), w.outputs, "a bias per output");
    #[cfg(target_arch = "x86_64")]
    if fma && crate::native::attend::fma_available() {
        // SAFETY: the CPU has AVX2 and FMA, checked just above.
        return unsafe { wide::affine(x, rows, w, bias, y) };
    }
    plain(x, rows, w, bias, y);
}

/// [`affine`] in plain code, the order of the wide kernel.
fn plain(x: &[f32], rows: usize, w: &Panels, bias: &[f32], y: &mut [MaybeUninit<f32>]) {
    let (k_n, n) = (w.inner, w.outputs);
    for p in 0..n.div_ceil(PANEL) {
        let panel = w.panel(p);
        let cols = PANEL.min(n - p * PANEL);
        for r in 0..rows {
            let xr = &x[r * k_n..][..k_n];
            let mut acc = [0.0f32; PANEL];
            for (k, &a) in xr.iter().enumerate() {
                let b = &panel[k * PANEL..][..PANEL];
                for c in 0..PANEL {
                    acc[c] = a.mul_add(b[c], acc[c]);
                }
            }
            for c in 0..cols {
                y[r * n + p * PANEL + c] = MaybeUninit::new(acc[c] + bias[p * PANEL + c]);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod wide {
    use super::{Panels, PANEL, ROWS};
    use std::arch::x86_64::*;
    use std::mem::MaybeUninit;

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn affine(
        x: &[f32],
        rows: usize,
        w: &Panels,
        bias: &[f32],
        y: &mut [MaybeUninit<f32>],
    ) {
        let n = w.outputs;
        for p in 0..n.div_ceil(PANEL) {
            let panel = w.panel(p);
            let mut r = 0;
            while r + ROWS <= rows {
                // SAFETY: rows r..r + ROWS exist (the asserts of the caller), the features are on.
                unsafe { tile::<ROWS>(x, r, w, p, panel, bias, y) };
                r += ROWS;
            }
            // SAFETY: as above, for the remaining rows.
            unsafe {
                match rows - r {
                    0 => {}
                    1 => tile::<1>(x, r, w, p, panel, bias, y),
                    2 => tile::<2>(x, r, w, p, panel, bias, y),
                    3 => tile::<3>(x, r, w, p, panel, bias, y),
                    4 => tile::<4>(x, r, w, p, panel, bias, y),
                    _ => tile::<5>(x, r, w, p, panel, bias, y),
                }
            }
        }
    }

    /// Rows `r0..r0 + R` against panel `p`.
    #[inline(always)]
    unsafe fn tile<const R: usize>(
        x: &[f32],
        r0: usize,
        w: &Panels,
        p: usize,
        panel: &[f32],
        bias: &[f32],
        y: &mut [MaybeUninit<f32>],
    ) {
        let (k_n, n) = (w.inner, w.outputs);
        let xp = x.as_ptr().add(r0 * k_n);
        let bp = panel.as_ptr();
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        for k in 0..k_n {
            let b0 = _mm256_loadu_ps(bp.add(k * PANEL));
            let b1 = _mm256_loadu_ps(bp.add(k * PANEL + 8));
            for (i, a) in acc.iter_mut().enumerate() {
                let xa = _mm256_broadcast_ss(&*xp.add(i * k_n + k));
                a[0] = _mm256_fmadd_ps(xa, b0, a[0]);
                a[1] = _mm256_fmadd_ps(xa, b1, a[1]);
            }
        }
        let cols = PANEL.min(n - p * PANEL);
        let bias = &bias[p * PANEL..][..cols];
        for (i, a) in acc.iter().enumerate() {
            let out = &mut y[(r0 + i) * n + p * PANEL..][..cols];
            if cols == PANEL {
                let o = out.as_mut_ptr().cast::<f32>();
                _mm256_storeu_ps(o, _mm256_add_ps(a[0], _mm256_loadu_ps(bias.as_ptr())));
                _mm256_storeu_ps(
                    o.add(8),
                    _mm256_add_ps(a[1], _mm256_loadu_ps(bias.as_ptr().add(8))),
                );
            } else {
                let mut lanes = [0.0f32; PANEL];
                _mm256_storeu_ps(lanes.as_mut_ptr(), a[0]);
                _mm256_storeu_ps(lanes.as_mut_ptr().add(8), a[1]);
                for c in 0..cols {
                    out[c] = MaybeUninit::new(lanes[c] + bias[c]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::native::uniform;

    #[test]
    fn affine_matches_an_f64_product_and_the_plain_code_bit_for_bit() {
        // Reference: x W^T + b in f64 (plain loops); and the plain build of the kernel, whose
        // bits the AVX2/FMA build must give, for widths with and without a partial panel and
        // row counts with and without a partial tile.
        for (rows, inner, outputs) in [(13, 64, 192), (6, 64, 64), (1, 256, 64), (7, 20, 37)] {
            let x = uniform(rows * inner, 1);
            let wt = Array2::from_shape_vec((inner, outputs), uniform(inner * outputs, 2)).unwrap();
            let bias = uniform(outputs, 3);
            let panels = Panels::pack(&wt);
            let y = affine_new(&x, rows, &panels, &bias, true);
            let mut y_plain = vec![MaybeUninit::new(f32::NAN); rows * outputs];
            plain(&x, rows, &panels, &bias, &mut y_plain);
            // SAFETY: every entry was initialised (to NaN) before `plain` wrote it.
            let y_plain: Vec<f32> = y_plain.iter().map(|v| unsafe { v.assume_init() }).collect();
            for r in 0..rows {
                for c in 0..outputs {
                    let want: f64 = (0..inner)
                        .map(|k| x[r * inner + k] as f64 * wt[[k, c]] as f64)
                        .sum::<f64>()
                        + bias[c] as f64;
                    let got = y[r * outputs + c];
                    assert!(
                        (got as f64 - want).abs() < 1e-5,
                        "{rows}x{inner}x{outputs} ({r}, {c})"
                    );
                    assert_eq!(
                        got.to_bits(),
                        y_plain[r * outputs + c].to_bits(),
                        "({r}, {c})"
                    );
                }
            }
        }
    }
}
