//! The fixed-capacity KV cache: one key and one value buffer `[S, H, C, hd]` per layer, owned by
//! the host and lent to the decode graph read-only.
//!
//! A slot is one distinct beam state; several rows of the batch may share a slot. Only positions
//! `0..filled` of each head are ever copied, since the graph ignores the rest; a decode step
//! writes its one new position into these buffers in place.

use crate::ModelError;
use ort::value::{DynValue, Tensor};

/// The model's cache geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct KvDims {
    pub layers: usize,
    pub heads: usize,
    pub head_dim: usize,
}

/// Per-layer key and value buffers of `slots` beams and `capacity` positions, `filled` valid.
pub(crate) struct KvCache {
    pub keys: Vec<DynValue>,
    pub values: Vec<DynValue>,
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
        slots as i64,
        d.heads as i64,
        capacity as i64,
        d.head_dim as i64,
    ];
    Tensor::from_array((shape, buf))
        .map(|t| t.into_dyn())
        .map_err(|e| runtime("creating a KV cache tensor", e))
}

/// Copies one layer of `src` laid out `[src_slots, H, src_cap, hd]` (first `filled` positions
/// valid) into a new `[pick.len(), H, dst_cap, hd]` buffer whose slot `i` is source slot `pick[i]`.
fn gather_buf(
    d: KvDims,
    src: &[f32],
    src_cap: usize,
    pick: &[usize],
    dst_cap: usize,
    filled: usize,
) -> Vec<f32> {
    let hd = d.head_dim;
    // Every byte is written once: the valid run copied, the rest zeroed. The graphs mask the
    // slots at and above `filled`, but their values still enter the attention product with
    // weight zero, so they must be finite (zero).
    let mut out = Vec::with_capacity(pick.len() * d.heads * dst_cap * hd);
    let run = filled * hd;
    for &s in pick {
        for h in 0..d.heads {
            let from = (s * d.heads + h) * src_cap * hd;
            out.extend_from_slice(&src[from..from + run]);
            out.resize(out.len() + (dst_cap - filled) * hd, 0.0);
        }
    }
    out
}

/// Writes `new` (`[S, H, t, hd]`, one layer's `t` new slots) into `dst` (`[S, H, cap, hd]`) at
/// positions `position..position + t`.
fn write_slots(d: KvDims, dst: &mut [f32], cap: usize, position: usize, new: &[f32], t: usize) {
    let run = t * d.head_dim;
    for (row, chunk) in new.chunks_exact(run).enumerate() {
        let to = (row * cap + position) * d.head_dim;
        dst[to..to + run].copy_from_slice(chunk);
    }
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
        let layer = slots * d.heads * filled * d.head_dim;
        let split = |all: &[f32]| -> Result<Vec<DynValue>, ModelError> {
            all.chunks_exact(layer.max(1))
                .take(d.layers)
                .map(|src| {
                    value(
                        d,
                        slots,
                        capacity,
                        gather_buf(d, src, filled, &pick, capacity, filled),
                    )
                })
                .collect()
        };
        Ok(Self {
            keys: split(data(keys)?)?,
            values: split(data(values)?)?,
            slots,
            capacity,
            filled,
        })
    }

    /// A new cache whose slot `i` is this cache's slot `pick[i]` (duplicates allowed).
    pub fn gather(&self, d: KvDims, pick: &[usize]) -> Result<Self, ModelError> {
        let regather = |layers: &[DynValue]| -> Result<Vec<DynValue>, ModelError> {
            layers
                .iter()
                .map(|v| {
                    let buf =
                        gather_buf(d, data(v)?, self.capacity, pick, self.capacity, self.filled);
                    value(d, pick.len(), self.capacity, buf)
                })
                .collect()
        };
        Ok(Self {
            keys: regather(&self.keys)?,
            values: regather(&self.values)?,
            slots: pick.len(),
            capacity: self.capacity,
            filled: self.filled,
        })
    }

    /// Writes a decode step's new keys and values (`[L, S, H, 1, hd]` each) at position
    /// `filled` of every layer, in place, and advances `filled`.
    pub fn push(
        &mut self,
        d: KvDims,
        new_keys: &DynValue,
        new_values: &DynValue,
    ) -> Result<(), ModelError> {
        self.push_many(d, new_keys, new_values, 1)
    }

    /// Writes `t` new positions (`[L, S, H, t, hd]` keys and values, as the extend graph
    /// returns them) at positions `filled..filled + t` of every layer, in place, and advances
    /// `filled` by `t`.
    pub fn push_many(
        &mut self,
        d: KvDims,
        new_keys: &DynValue,
        new_values: &DynValue,
        t: usize,
    ) -> Result<(), ModelError> {
        let position = self.filled;
        if position + t > self.capacity {
            return Err(ModelError::InvalidCall(format!(
                "cache positions {position}..{} are beyond its capacity {}",
                position + t,
                self.capacity
            )));
        }
        let layer = self.slots * d.heads * t * d.head_dim;
        for (bufs, new) in [(&mut self.keys, new_keys), (&mut self.values, new_values)] {
            let new = data(new)?;
            for (buf, src) in bufs.iter_mut().zip(new.chunks_exact(layer)) {
                let (_, dst) = buf
                    .try_extract_tensor_mut::<f32>()
                    .map_err(|e| runtime("writing the KV cache", e))?;
                write_slots(d, dst, self.capacity, position, src, t);
            }
        }
        self.filled += t;
        Ok(())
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
        let n = slots * d.heads * cap * d.head_dim;
        let src: Vec<f32> = (0..n).map(|i| i as f32).collect();
        let pick = [2, 0, 2];
        let out = gather_buf(d, &src, cap, &pick, 5, filled);
        for (i, &s) in pick.iter().enumerate() {
            for h in 0..3 {
                for p in 0..5 {
                    for e in 0..2 {
                        let got = out[((i * 3 + h) * 5 + p) * 2 + e];
                        let want = if p < filled {
                            src[((s * 3 + h) * cap + p) * 2 + e]
                        } else {
                            0.0
                        };
                        assert_eq!(got, want);
                    }
                }
            }
        }
    }

    #[test]
    fn write_slots_fills_a_run_of_positions_of_every_row() {
        // Compared against index arithmetic written out directly: rows of [t, hd] land at
        // positions position..position + t of each (slot, head) row of the buffer.
        let d = KvDims {
            layers: 1,
            heads: 2,
            head_dim: 2,
        };
        let (slots, cap, position, t) = (2, 6, 1, 3);
        let mut dst = vec![-1.0f32; slots * d.heads * cap * d.head_dim];
        let new: Vec<f32> = (0..slots * d.heads * t * d.head_dim)
            .map(|i| i as f32)
            .collect();
        write_slots(d, &mut dst, cap, position, &new, t);
        for r in 0..slots * d.heads {
            for p in 0..cap {
                for e in 0..2 {
                    let got = dst[(r * cap + p) * 2 + e];
                    let want = if (position..position + t).contains(&p) {
                        new[(r * t + p - position) * 2 + e]
                    } else {
                        -1.0
                    };
                    assert_eq!(got, want);
                }
            }
        }
    }

    #[test]
    fn write_slot_fills_one_position_of_every_row() {
        // Compared against index arithmetic written out directly.
        let d = KvDims {
            layers: 1,
            heads: 2,
            head_dim: 3,
        };
        let (slots, cap, position) = (2, 4, 2);
        let mut dst = vec![-1.0f32; slots * d.heads * cap * d.head_dim];
        let new: Vec<f32> = (0..slots * d.heads * d.head_dim)
            .map(|i| i as f32)
            .collect();
        write_slots(d, &mut dst, cap, position, &new, 1);
        for r in 0..slots * d.heads {
            for p in 0..cap {
                for e in 0..3 {
                    let got = dst[(r * cap + p) * 3 + e];
                    let want = if p == position { new[r * 3 + e] } else { -1.0 };
                    assert_eq!(got, want);
                }
            }
        }
    }
}
