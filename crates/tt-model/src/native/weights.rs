//! The weights of a format 4 model, read from its safetensors file by TT's state_dict names and
//! checked against `model.json`'s sizes.

use super::gemm::Panels;
use crate::metadata::{load_err, ModelMetadata};
use crate::ModelError;
use ndarray::Array2;
use safetensors::{Dtype, SafeTensors};
use std::path::Path;

/// One transformer block.
pub(crate) struct Block {
    pub ln1: Norm,
    pub ln2: Norm,
    /// Query, key and value projections side by side, `W^T` `[E, 3E]` (query first), biases
    /// `[3E]`.
    pub qkv: Linear,
    pub proj: Linear,
    pub fc: Linear,
    pub out: Linear,
}

/// A LayerNorm's scale and shift.
pub(crate) struct Norm {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// A linear map `y = x W^T + b`, kept as `W^T` (`[in, out]`, row-major) so that the matrix
/// product reads it in rows (PyTorch stores `W` as `[out, in]`).
pub(crate) struct Linear {
    pub weight_t: Array2<f32>,
    pub bias: Vec<f32>,
    /// `weight_t` packed for [`super::gemm::affine`].
    pub panels: Panels,
}

impl Linear {
    fn of(weight: Array2<f32>, bias: Vec<f32>) -> Self {
        Self::of_transposed(weight.t().as_standard_layout().into_owned(), bias)
    }

    fn of_transposed(weight_t: Array2<f32>, bias: Vec<f32>) -> Self {
        Self {
            panels: Panels::pack(&weight_t),
            weight_t,
            bias,
        }
    }
}

/// Every weight of the model.
pub(crate) struct Weights {
    /// `[V D + 1, E]`.
    pub tok_emb: Array2<f32>,
    /// `[block_size, E]`.
    pub pos_emb: Array2<f32>,
    pub blocks: Vec<Block>,
    pub ln_f: Norm,
    /// One `[E, V + 1]` map per position in a transition (TT's `[V + 1, E]`, transposed; TT's
    /// head has no bias, so a bias of zeros).
    pub head: Vec<Linear>,
}

struct Reader<'a> {
    file: SafeTensors<'a>,
    path: &'a Path,
}

impl Reader<'_> {
    /// The tensor `name`, which must be float32 of shape `shape`.
    fn tensor(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, ModelError> {
        let t = self
            .file
            .tensor(name)
            .map_err(|e| load_err(self.path, format!("tensor {name}: {e}")))?;
        if t.dtype() != Dtype::F32 || t.shape() != shape {
            return Err(load_err(
                self.path,
                format!(
                    "tensor {name} is {:?} {:?}, model.json implies F32 {shape:?}",
                    t.dtype(),
                    t.shape()
                ),
            ));
        }
        Ok(t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    }

    fn matrix(&self, name: &str, rows: usize, cols: usize) -> Result<Array2<f32>, ModelError> {
        let data = self.tensor(name, &[rows, cols])?;
        Ok(Array2::from_shape_vec((rows, cols), data).expect("checked shape"))
    }

    fn norm(&self, prefix: &str, e: usize) -> Result<Norm, ModelError> {
        Ok(Norm {
            weight: self.tensor(&format!("{prefix}.weight"), &[e])?,
            bias: self.tensor(&format!("{prefix}.bias"), &[e])?,
        })
    }

    fn linear(&self, prefix: &str, out: usize, inp: usize) -> Result<Linear, ModelError> {
        Ok(Linear::of(
            self.matrix(&format!("{prefix}.weight"), out, inp)?,
            self.tensor(&format!("{prefix}.bias"), &[out])?,
        ))
    }

    fn block(&self, i: usize, e: usize) -> Result<Block, ModelError> {
        let p = format!("blocks.{i}");
        let (q, k, v) = (
            self.linear(&format!("{p}.attn.query"), e, e)?,
            self.linear(&format!("{p}.attn.key"), e, e)?,
            self.linear(&format!("{p}.attn.value"), e, e)?,
        );
        let weight_t = ndarray::concatenate(
            ndarray::Axis(1),
            &[q.weight_t.view(), k.weight_t.view(), v.weight_t.view()],
        )
        .expect("equal heights");
        let bias = [q.bias, k.bias, v.bias].concat();
        Ok(Block {
            ln1: self.norm(&format!("{p}.ln1"), e)?,
            ln2: self.norm(&format!("{p}.ln2"), e)?,
            qkv: Linear::of_transposed(weight_t, bias),
            proj: self.linear(&format!("{p}.attn.proj"), e, e)?,
            fc: self.linear(&format!("{p}.mlp.0"), 4 * e, e)?,
            out: self.linear(&format!("{p}.mlp.2"), e, 4 * e)?,
        })
    }
}

impl Weights {
    /// Parses `bytes` (the safetensors file at `path`) for the sizes of `meta`.
    pub fn parse(bytes: &[u8], path: &Path, meta: &ModelMetadata) -> Result<Self, ModelError> {
        let file = SafeTensors::deserialize(bytes)
            .map_err(|e| load_err(path, format!("not a safetensors file: {e}")))?;
        let r = Reader { file, path };
        let (e, d, v1) = (meta.n_embd, meta.transition_dim, meta.vocab_size + 1);
        let pos = r.tensor("pos_emb", &[1, meta.block_size, e])?;
        let head = r.tensor("head.weight", &[d, v1, e])?;
        Ok(Self {
            tok_emb: r.matrix("tok_emb.weight", meta.vocab_size * d + 1, e)?,
            pos_emb: Array2::from_shape_vec((meta.block_size, e), pos).expect("checked shape"),
            blocks: (0..meta.n_layer)
                .map(|i| r.block(i, e))
                .collect::<Result<_, _>>()?,
            ln_f: r.norm("ln_f", e)?,
            head: head
                .chunks_exact(v1 * e)
                .map(|m| {
                    let m = Array2::from_shape_vec((v1, e), m.to_vec()).expect("checked shape");
                    Linear::of(m, vec![0.0; v1])
                })
                .collect(),
        })
    }
}
