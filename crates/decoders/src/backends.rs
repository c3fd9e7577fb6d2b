//! QP backends as configs name them: a [`BackendSpec`] (a registered name and that backend's
//! parameters) and the parameters of the built-in backends.

use std::fmt;

use portfolio::{ClarabelBackend, NativeBackend, OsqpBackend, QpBackend};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::config::{none_or, none_word, positive};
use crate::params::{ParamError, Params};
use crate::Registry;

/// A QP backend: its registered name and its parameters. TOML spells it as the name alone
/// (`backend = "osqp"`, default parameters) or as a table (`backend = { name = "osqp",
/// eps = 1e-8 }`); resolved, it is always the table with every parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct BackendSpec {
    /// Registered backend name.
    pub name: String,
    /// The backend's parameters (without `name`).
    pub params: toml::Table,
}

impl BackendSpec {
    /// Backend `name` with its default parameters.
    pub fn named(name: impl Into<String>) -> Self {
        BackendSpec {
            name: name.into(),
            params: toml::Table::new(),
        }
    }
}

impl fmt::Display for BackendSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name)
    }
}

impl Serialize for BackendSpec {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = toml::Table::new();
        t.insert("name".into(), toml::Value::String(self.name.clone()));
        t.extend(self.params.clone());
        t.serialize(s)
    }
}

impl<'de> Deserialize<'de> for BackendSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        match toml::Value::deserialize(d)? {
            toml::Value::String(name) => Ok(BackendSpec::named(name)),
            toml::Value::Table(mut t) => match t.remove("name") {
                Some(toml::Value::String(name)) => Ok(BackendSpec { name, params: t }),
                _ => Err(D::Error::custom(
                    "a backend table needs a string `name` (a registered backend)",
                )),
            },
            other => Err(D::Error::custom(format!(
                "expected a backend name or a table with `name`, found a {}",
                other.type_str()
            ))),
        }
    }
}

/// Parameters of the native active-set backend.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NativeParams {
    /// Cap on active-set changes; `"none"`: `10 N + 100`.
    #[serde(deserialize_with = "none_or", serialize_with = "none_word")]
    pub max_iterations: Option<usize>,
}

impl Params for NativeParams {
    fn resolve(self, _: &Registry) -> Result<Self, ParamError> {
        if let Some(n) = self.max_iterations {
            positive("max_iterations", n)?;
        }
        Ok(self)
    }
}

impl NativeParams {
    /// The backend.
    pub fn build(&self) -> Box<dyn QpBackend> {
        let b = NativeBackend::default();
        Box::new(match self.max_iterations {
            Some(n) => b.with_max_iterations(n),
            None => b,
        })
    }
}

/// Parameters of the Clarabel backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClarabelParams {
    /// Clarabel's `max_iter`.
    pub max_iterations: u32,
}

impl Default for ClarabelParams {
    fn default() -> Self {
        ClarabelParams {
            max_iterations: ClarabelBackend::default().max_iterations,
        }
    }
}

impl Params for ClarabelParams {
    fn resolve(self, _: &Registry) -> Result<Self, ParamError> {
        positive("max_iterations", self.max_iterations as usize)?;
        Ok(self)
    }
}

impl ClarabelParams {
    /// The backend.
    pub fn build(&self) -> Box<dyn QpBackend> {
        Box::new(ClarabelBackend {
            max_iterations: self.max_iterations,
        })
    }
}

/// Parameters of the OSQP backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OsqpParams {
    /// Absolute and relative ADMM tolerances.
    pub eps: f64,
    /// OSQP's `max_iter`.
    pub max_iterations: u32,
}

impl Default for OsqpParams {
    fn default() -> Self {
        let d = OsqpBackend::default();
        OsqpParams {
            eps: d.eps,
            max_iterations: d.max_iterations,
        }
    }
}

impl Params for OsqpParams {
    fn resolve(self, _: &Registry) -> Result<Self, ParamError> {
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(ParamError::field(
                "eps",
                format!("{} must be finite and > 0", self.eps),
            ));
        }
        positive("max_iterations", self.max_iterations as usize)?;
        Ok(self)
    }
}

impl OsqpParams {
    /// The backend.
    pub fn build(&self) -> Box<dyn QpBackend> {
        Box::new(OsqpBackend {
            eps: self.eps,
            max_iterations: self.max_iterations,
        })
    }
}
