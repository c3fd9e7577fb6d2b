//! One call of each graph: building inputs, timing the runtime, checking output shapes.

use super::kv::{runtime, KvCache, KvDims};
use crate::{ModelError, ModelTimings, Token};
use ndarray::Array2;
use ort::session::{Session, SessionInputValue};
use ort::value::{DynValue, Tensor};
use std::borrow::Cow;
use std::time::Instant;

fn shape_of(v: &DynValue, what: &str) -> Result<Vec<i64>, ModelError> {
    v.try_extract_tensor::<f32>()
        .map(|(s, _)| s.to_vec())
        .map_err(|e| runtime(what, e))
}

fn expect_shape(v: &DynValue, what: &str, want: &[i64]) -> Result<(), ModelError> {
    let got = shape_of(v, what)?;
    if got != want {
        return Err(ModelError::Runtime(format!(
            "{what} has shape {got:?}, expected {want:?} from model.json"
        )));
    }
    Ok(())
}

fn take(out: &mut ort::session::SessionOutputs<'_>, name: &str) -> Result<DynValue, ModelError> {
    out.remove(name)
        .ok_or_else(|| ModelError::Runtime(format!("graph returned no output `{name}`")))
}

/// Full-window forward pass over `windows` (equal lengths `t`): returns the next-token logits
/// after the last position of each window, `[W, V+1]`, and a cache of `capacity` positions.
pub(crate) fn prefill(
    session: &mut Session,
    timings: &mut ModelTimings,
    dims: KvDims,
    vocab: usize,
    windows: &[&[Token]],
    capacity: usize,
) -> Result<(Array2<f32>, KvCache), ModelError> {
    let w = windows.len();
    let t = windows[0].len();
    let mut flat = Vec::with_capacity(w * t);
    for win in windows {
        debug_assert_eq!(win.len(), t);
        flat.extend(win.iter().map(|&x| i64::from(x)));
    }
    let tokens = Tensor::from_array((vec![w as i64, t as i64], flat))
        .map_err(|e| runtime("creating the prefill input", e))?;
    let started = Instant::now();
    let mut out = session
        .run(ort::inputs!["tokens" => tokens])
        .map_err(|e| runtime("prefill", e))?;
    let spent = started.elapsed();
    timings.runtime += spent;
    timings.prefill_time += spent;
    timings.prefill_runs += 1;
    timings.prefill_tokens += (w * t) as u64;
    timings.prefill_attended += (w * t * (t + 1) / 2) as u64;
    let logits_v = take(&mut out, "logits")?;
    let keys = take(&mut out, "keys")?;
    let values = take(&mut out, "values")?;
    drop(out);
    let v1 = vocab + 1;
    expect_shape(
        &logits_v,
        "prefill logits",
        &[w as i64, t as i64, v1 as i64],
    )?;
    let kv = [
        dims.layers as i64,
        w as i64,
        dims.heads as i64,
        t as i64,
        dims.head_dim as i64,
    ];
    expect_shape(&keys, "prefill keys", &kv)?;
    expect_shape(&values, "prefill values", &kv)?;
    let (_, data) = logits_v
        .try_extract_tensor::<f32>()
        .map_err(|e| runtime("reading prefill logits", e))?;
    let logits = last_positions(data, w, t, v1);
    let cache = KvCache::from_prefill(dims, &keys, &values, w, t, capacity)?;
    Ok((logits, cache))
}

/// One cached step: `tokens[i]` at window position `cache.filled` for slot `i`. Returns the
/// logits `[S, V+1]`; the graph reads the cache buffers in place and only the new position is
/// written back into them.
pub(crate) fn decode(
    session: &mut Session,
    timings: &mut ModelTimings,
    dims: KvDims,
    vocab: usize,
    mut cache: KvCache,
    tokens: &[Token],
) -> Result<(Array2<f32>, KvCache), ModelError> {
    let s = tokens.len();
    debug_assert_eq!(s, cache.slots);
    let position = cache.filled;
    if position >= cache.capacity {
        return Err(ModelError::InvalidCall(format!(
            "cache position {position} is beyond its capacity {}",
            cache.capacity
        )));
    }
    let tok = Tensor::from_array((
        vec![s as i64, 1],
        tokens.iter().map(|&x| i64::from(x)).collect::<Vec<i64>>(),
    ))
    .map_err(|e| runtime("creating the decode input", e))?;
    let inputs = cached_inputs("token", tok, position, &cache, "decode")?;
    let started = Instant::now();
    let mut out = session.run(inputs).map_err(|e| runtime("decode", e))?;
    let spent = started.elapsed();
    timings.runtime += spent;
    timings.decode_time += spent;
    timings.decode_runs += 1;
    timings.decode_rows += s as u64;
    timings.decode_attended += (s * (position + 1)) as u64;
    timings.cache_positions_read += (s * position) as u64;
    let v1 = vocab + 1;
    let (logits_v, keys, values) =
        cached_outputs(&mut out, dims, &[s as i64, v1 as i64], 1, "decode")?;
    drop(out);
    cache.push(dims, &keys, &values)?;
    let (_, data) = logits_v
        .try_extract_tensor::<f32>()
        .map_err(|e| runtime("reading decode logits", e))?;
    let logits =
        Array2::from_shape_vec((s, v1), data.to_vec()).map_err(|e| runtime("decode logits", e))?;
    Ok((logits, cache))
}

/// One multi-token cached pass (format 3's extend graph): `tokens[i]` (all of one length `T`)
/// at window positions `cache.filled..cache.filled + T` for slot `i`. Returns the logits after
/// each row's last token, `[S, V+1]`, and the cache with the `T` new positions written.
pub(crate) fn extend(
    session: &mut Session,
    timings: &mut ModelTimings,
    dims: KvDims,
    vocab: usize,
    mut cache: KvCache,
    tokens: &[&[Token]],
) -> Result<(Array2<f32>, KvCache), ModelError> {
    let s = tokens.len();
    debug_assert_eq!(s, cache.slots);
    let t = tokens[0].len();
    let position = cache.filled;
    if t == 0 || position + t > cache.capacity {
        return Err(ModelError::InvalidCall(format!(
            "extend of {t} tokens at position {position} does not fit the cache capacity {}",
            cache.capacity
        )));
    }
    let mut flat = Vec::with_capacity(s * t);
    for row in tokens {
        debug_assert_eq!(row.len(), t);
        flat.extend(row.iter().map(|&x| i64::from(x)));
    }
    let tok = Tensor::from_array((vec![s as i64, t as i64], flat))
        .map_err(|e| runtime("creating the extend input", e))?;
    let inputs = cached_inputs("tokens", tok, position, &cache, "extend")?;
    let started = Instant::now();
    let mut out = session.run(inputs).map_err(|e| runtime("extend", e))?;
    let spent = started.elapsed();
    timings.runtime += spent;
    timings.extend_time += spent;
    timings.extend_runs += 1;
    timings.extend_tokens += (s * t) as u64;
    timings.extend_attended += (s * (t * position + t * (t + 1) / 2)) as u64;
    timings.cache_positions_read += (s * position) as u64;
    let v1 = vocab + 1;
    let (logits_v, keys, values) = cached_outputs(
        &mut out,
        dims,
        &[s as i64, t as i64, v1 as i64],
        t,
        "extend",
    )?;
    drop(out);
    cache.push_many(dims, &keys, &values, t)?;
    let (_, data) = logits_v
        .try_extract_tensor::<f32>()
        .map_err(|e| runtime("reading extend logits", e))?;
    let logits = last_positions(data, s, t, v1);
    Ok((logits, cache))
}

/// The inputs of a cached pass: its tokens (under `name`), the window position of the first,
/// then every layer's cache buffers, lent to the graph in place.
fn cached_inputs<'a>(
    name: &'static str,
    tokens: Tensor<i64>,
    position: usize,
    cache: &'a KvCache,
    what: &str,
) -> Result<Vec<(Cow<'a, str>, SessionInputValue<'a>)>, ModelError> {
    let pos = Tensor::from_array((vec![1i64], vec![position as i64]))
        .map_err(|e| runtime(&format!("creating the {what} position"), e))?;
    let mut inputs: Vec<(Cow<'a, str>, SessionInputValue<'a>)> =
        Vec::with_capacity(2 + cache.keys.len() + cache.values.len());
    inputs.push((name.into(), tokens.into()));
    inputs.push(("position".into(), pos.into()));
    for (kind, bufs) in [("cache_keys", &cache.keys), ("cache_values", &cache.values)] {
        for (l, buf) in bufs.iter().enumerate() {
            inputs.push((format!("{kind}_{l}").into(), buf.into()));
        }
    }
    Ok(inputs)
}

/// A cached pass's logits (of shape `logits_shape`) and the keys and values of its `t` new
/// positions (`[L, S, H, t, hd]`), each checked against the shape model.json implies.
fn cached_outputs(
    out: &mut ort::session::SessionOutputs<'_>,
    dims: KvDims,
    logits_shape: &[i64],
    t: usize,
    what: &str,
) -> Result<(DynValue, DynValue, DynValue), ModelError> {
    let logits = take(out, "logits")?;
    let keys = take(out, "new_keys")?;
    let values = take(out, "new_values")?;
    expect_shape(&logits, &format!("{what} logits"), logits_shape)?;
    let kv = [
        dims.layers as i64,
        logits_shape[0],
        dims.heads as i64,
        t as i64,
        dims.head_dim as i64,
    ];
    expect_shape(&keys, &format!("{what} new_keys"), &kv)?;
    expect_shape(&values, &format!("{what} new_values"), &kv)?;
    Ok((logits, keys, values))
}

/// The logits after the last of `t` positions of each of `rows` rows, from a `[rows, t, v1]`
/// buffer.
fn last_positions(data: &[f32], rows: usize, t: usize, v1: usize) -> Array2<f32> {
    let mut logits = Array2::zeros((rows, v1));
    for (r, mut row) in logits.outer_iter_mut().enumerate() {
        let from = (r * t + t - 1) * v1;
        row.as_slice_mut()
            .expect("fresh arrays are contiguous")
            .copy_from_slice(&data[from..from + v1]);
    }
    logits
}
