//! Which implementation of the Trajectory Transformer plays an experiment's episodes.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// The model runtime of an experiment (the config's top-level `runtime`). Both compute TT's
/// forward pass from the same exported model and agree to float rounding, so a run's numbers
/// depend on it: a run on the native runtime has another id than the same run on ONNX Runtime.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelRuntime {
    /// ONNX Runtime on the exported graphs (any model format). Records made before the
    /// runtime was configurable used it, and its runs keep their ids.
    #[default]
    Onnx,
    /// The Rust forward pass over `weights.safetensors` (model format 4), with tree attention
    /// over the beams' shared prefixes; its numbers do not depend on the thread count.
    Native,
}

impl ModelRuntime {
    /// Every runtime, in the order errors list them.
    pub const ALL: [ModelRuntime; 2] = [ModelRuntime::Onnx, ModelRuntime::Native];

    /// The name a config writes (`"onnx"`, `"native"`).
    pub fn as_str(self) -> &'static str {
        match self {
            ModelRuntime::Onnx => "onnx",
            ModelRuntime::Native => "native",
        }
    }
}

impl fmt::Display for ModelRuntime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ModelRuntime {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|r| r.as_str() == s)
            .ok_or_else(|| {
                let names: Vec<String> = Self::ALL
                    .iter()
                    .map(|r| format!("{:?}", r.as_str()))
                    .collect();
                format!("unknown runtime {s:?}: allowed {}", names.join(", "))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for r in ModelRuntime::ALL {
            assert_eq!(r.as_str().parse::<ModelRuntime>(), Ok(r));
        }
        let e = "ort".parse::<ModelRuntime>().unwrap_err();
        assert_eq!(e, r#"unknown runtime "ort": allowed "onnx", "native""#);
    }
}
