//! Checks that the graphs have the signature `docs/model-format.md` promises and that their
//! static dimensions agree with `model.json`.

use crate::metadata::{load_err, ModelMetadata};
use crate::ModelError;
use ort::session::Session;
use ort::value::{TensorElementType, ValueType};
use std::path::Path;

/// One expected input or output: name, element type, and per-axis expected size (`None` for a
/// dynamic axis such as the batch).
pub(crate) struct Port {
    pub name: String,
    pub ty: TensorElementType,
    pub dims: Vec<Option<i64>>,
}

/// The prefill graph's expected signature.
pub(crate) fn prefill_ports(m: &ModelMetadata) -> (Vec<Port>, Vec<Port>) {
    let kv = kv_dims(m, None);
    (
        vec![port("tokens", TensorElementType::Int64, vec![None, None])],
        vec![
            port(
                "logits",
                TensorElementType::Float32,
                vec![None, None, Some(m.vocab_size as i64 + 1)],
            ),
            port("keys", TensorElementType::Float32, kv.clone()),
            port("values", TensorElementType::Float32, kv),
        ],
    )
}

/// The decode graph's expected signature: per-layer caches `[B, H, C, hd]` in, the new slot
/// `[L, B, H, 1, hd]` out.
pub(crate) fn decode_ports(m: &ModelMetadata) -> (Vec<Port>, Vec<Port>) {
    let slot = kv_dims(m, Some(1));
    (
        cached_inputs(m, "token", Some(1)),
        vec![
            port(
                "logits",
                TensorElementType::Float32,
                vec![None, Some(m.vocab_size as i64 + 1)],
            ),
            port("new_keys", TensorElementType::Float32, slot.clone()),
            port("new_values", TensorElementType::Float32, slot),
        ],
    )
}

/// The extend graph's expected signature: `T` tokens per row and per-layer caches `[B, H, C,
/// hd]` in, logits `[B, T, V+1]` and the new slots `[L, B, H, T, hd]` out.
pub(crate) fn extend_ports(m: &ModelMetadata) -> (Vec<Port>, Vec<Port>) {
    let slots = kv_dims(m, None);
    (
        cached_inputs(m, "tokens", None),
        vec![
            port(
                "logits",
                TensorElementType::Float32,
                vec![None, None, Some(m.vocab_size as i64 + 1)],
            ),
            port("new_keys", TensorElementType::Float32, slots.clone()),
            port("new_values", TensorElementType::Float32, slots),
        ],
    )
}

/// The inputs of a cached graph: its tokens `[B, t]` (under `name`), the position, and the
/// per-layer caches `[B, H, C, hd]`, keys then values.
fn cached_inputs(m: &ModelMetadata, name: &str, t: Option<i64>) -> Vec<Port> {
    let layer = vec![None, Some(m.n_head as i64), None, Some(m.head_dim() as i64)];
    let mut inputs = vec![
        port(name, TensorElementType::Int64, vec![None, t]),
        port("position", TensorElementType::Int64, vec![Some(1)]),
    ];
    for kind in ["cache_keys", "cache_values"] {
        for l in 0..m.n_layer {
            inputs.push(port(
                format!("{kind}_{l}"),
                TensorElementType::Float32,
                layer.clone(),
            ));
        }
    }
    inputs
}

fn kv_dims(m: &ModelMetadata, t: Option<i64>) -> Vec<Option<i64>> {
    vec![
        Some(m.n_layer as i64),
        None,
        Some(m.n_head as i64),
        t,
        Some(m.head_dim() as i64),
    ]
}

fn port(name: impl Into<String>, ty: TensorElementType, dims: Vec<Option<i64>>) -> Port {
    Port {
        name: name.into(),
        ty,
        dims,
    }
}

/// Compares a session's declared inputs and outputs with the expected ports. Extra outputs are
/// tolerated (they are never read); missing ones, wrong types and wrong static sizes are errors
/// naming the graph file, the port and the metadata field it disagrees with.
pub(crate) fn check_signature(
    session: &Session,
    path: &Path,
    inputs: &[Port],
    outputs: &[Port],
) -> Result<(), ModelError> {
    if session.inputs().len() != inputs.len() {
        let names: Vec<&str> = session.inputs().iter().map(|o| o.name()).collect();
        return Err(load_err(
            path,
            format!(
                "graph has inputs {names:?}, expected {:?}",
                inputs.iter().map(|p| p.name.as_str()).collect::<Vec<_>>()
            ),
        ));
    }
    for (kind, declared, expected) in [
        ("input", session.inputs(), inputs),
        ("output", session.outputs(), outputs),
    ] {
        for want in expected {
            let Some(got) = declared.iter().find(|o| o.name() == want.name) else {
                return Err(load_err(
                    path,
                    format!("graph has no {kind} `{}`", want.name),
                ));
            };
            let ValueType::Tensor { ty, shape, .. } = got.dtype() else {
                return Err(load_err(
                    path,
                    format!("{kind} `{}` is not a tensor", want.name),
                ));
            };
            if *ty != want.ty {
                return Err(load_err(
                    path,
                    format!(
                        "{kind} `{}` has element type {ty:?}, expected {:?}",
                        want.name, want.ty
                    ),
                ));
            }
            if shape.len() != want.dims.len() {
                return Err(load_err(
                    path,
                    format!(
                        "{kind} `{}` has rank {}, expected {}",
                        want.name,
                        shape.len(),
                        want.dims.len()
                    ),
                ));
            }
            for (axis, (&have, want_dim)) in shape.iter().zip(&want.dims).enumerate() {
                if let Some(w) = want_dim {
                    if have >= 0 && have != *w {
                        return Err(load_err(
                            path,
                            format!(
                                "{kind} `{}` axis {axis} is {have} but model.json implies {w} \
                                 (vocab_size / n_layer / n_head / n_embd disagree with the graph)",
                                want.name
                            ),
                        ));
                    }
                }
            }
        }
    }
    Ok(())
}
