//! The fixed-capacity KV cache buffers `[L, S, H, C, hd]` and the host-side copies between them.
//!
//! A slot is one distinct beam state; several rows of the batch may share a slot. Only slots
//! `0..filled` of each head are ever copied, since the graph ignores the rest.

use crate::ModelError;
use ort::value::{DynValue, Tensor};

/// The model's cache geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct KvDims {
    pub layers: usize,
    pub heads: usize,
    pub head_dim: usize,
}

/// A key and a value buffer of `slots` beams and `capacity` positions, `filled` of them valid.
pub(crate) struct KvCache {
    pub keys: DynValue,
    pub values: DynValue,
    pub slots: usize,
    pub capacity: usize,
    pub filled: usize,
}

pub(crate) fn runtime(what: &str, e: impl std::fmt::Display) -> ModelError {
    ModelError::Runtime(format!("{what}: {e}"))
}

fn data(v: &DynValue) -> Result<&[f32], ModelError> {
    v.try_extract_tensor::<f32>()
        .map(|(_, d)| d)
        .map_err(|e| runtime("reading the KV cache", e))
}

fn value(d: KvDims, slots: usize, capacity: usize, buf: Vec<f32>) -> Result<DynValue, ModelError> {
    let shape = vec![
        d.layers as i64,
        slots as i64,
        d.heads as i64,
        capacity as i64,
        d.head_dim as i64,
    ];
    Tensor::from_array((shape, buf))
        .map(|t| t.into_dyn())
        .map_err(|e| runtime("creating a KV cache tensor", e))
}

/// Copies `src` laid out `[L, src_slots, H, src_cap, hd]` (first `filled` positions valid) into
/// a new `[L, pick.len(), H, dst_cap, hd]` buffer whose slot `i` is source slot `pick[i]`.
fn gather_buf(
    d: KvDims,
    src: &[f32],
    src_slots: usize,
    src_cap: usize,
    pick: &[usize],
    dst_cap: usize,
    filled: usize,
) -> Vec<f32> {
    let hd = d.head_dim;
    let mut out = vec![0.0f32; d.layers * pick.len() * d.heads * dst_cap * hd];
    let run = filled * hd;
    for l in 0..d.layers {
        for (i, &s) in pick.iter().enumerate() {
            for h in 0..d.heads {
                let from = ((l * src_slots + s) * d.heads + h) * src_cap * hd;
                let to = ((l * pick.len() + i) * d.heads + h) * dst_cap * hd;
                out[to..to + run].copy_from_slice(&src[from..from + run]);
            }
        }
    }
    out
}

impl KvCache {
    /// A cache of `capacity` positions from prefill outputs `[L, slots, H, T, hd]` (T = filled).
    pub fn from_prefill(
        d: KvDims,
        keys: &DynValue,
        values: &DynValue,
        slots: usize,
        filled: usize,
        capacity: usize,
    ) -> Result<Self, ModelError> {
        let pick: Vec<usize> = (0..slots).collect();
        let k = gather_buf(d, data(keys)?, slots, filled, &pick, capacity, filled);
        let v = gather_buf(d, data(values)?, slots, filled, &pick, capacity, filled);
        Ok(Self {
            keys: value(d, slots, capacity, k)?,
            values: value(d, slots, capacity, v)?,
            slots,
            capacity,
            filled,
        })
    }

    /// A new cache whose slot `i` is this cache's slot `pick[i]` (duplicates allowed).
    pub fn gather(&self, d: KvDims, pick: &[usize]) -> Result<Self, ModelError> {
        let k = gather_buf(
            d,
            data(&self.keys)?,
            self.slots,
            self.capacity,
            pick,
            self.capacity,
            self.filled,
        );
        let v = gather_buf(
            d,
            data(&self.values)?,
            self.slots,
            self.capacity,
            pick,
            self.capacity,
            self.filled,
        );
        Ok(Self {
            keys: value(d, pick.len(), self.capacity, k)?,
            values: value(d, pick.len(), self.capacity, v)?,
            slots: pick.len(),
            capacity: self.capacity,
            filled: self.filled,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gather_picks_slots_and_positions() {
        // Compared against index arithmetic written out directly.
        let d = KvDims {
            layers: 2,
            heads: 3,
            head_dim: 2,
        };
        let (slots, cap, filled) = (3, 4, 3);
        let n = d.layers * slots * d.heads * cap * d.head_dim;
        let src: Vec<f32> = (0..n).map(|i| i as f32).collect();
        let pick = [2, 0, 2];
        let out = gather_buf(d, &src, slots, cap, &pick, 5, filled);
        for l in 0..2 {
            for (i, &s) in pick.iter().enumerate() {
                for h in 0..3 {
                    for p in 0..5 {
                        for e in 0..2 {
                            let got = out[(((l * 3 + i) * 3 + h) * 5 + p) * 2 + e];
                            let want = if p < filled {
                                src[(((l * slots + s) * 3 + h) * cap + p) * 2 + e]
                            } else {
                                0.0
                            };
                            assert_eq!(got, want);
                        }
                    }
                }
            }
        }
    }
}
