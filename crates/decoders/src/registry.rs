//! The runtime registry: every decoder kind and QP backend a config can name, each with its
//! typed parameters ([`Params`]) and its constructor. [`Registry::with_builtins`] holds the
//! decoders `beam`, `diverse_beam`, `sampling`, `pbs` and the backends `native`, `clarabel`,
//! `osqp`; a user's crate adds its own with one [`Registry::register`] (or
//! [`Registry::register_backend`]) call each and hands the registry to `pbs::cli::main`.

use std::fmt;
use std::marker::PhantomData;

use portfolio::QpBackend;

use crate::backends::{BackendSpec, ClarabelParams, NativeParams, OsqpParams};
use crate::config::TtSearchParams;
use crate::diverse_beam::{DiverseBeam, DiverseParams};
use crate::params::{ParamError, Params, WithSearch};
use crate::pbs::{Pbs, PbsParams};
use crate::sampling::{Sampling, SamplingParams};
use crate::{BeamSearch, ConfigError, Decoder};

/// What a registration can get wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RegistryError {
    /// The name is taken (by a built-in or an earlier registration).
    #[error("{what} {name:?} is already registered (registered {what}s: {})", registered.join(", "))]
    Duplicate {
        /// `decoder` or `backend`.
        what: &'static str,
        /// The name registered twice.
        name: String,
        /// The names registered before.
        registered: Vec<String>,
    },
    /// The name cannot be written in a config (empty, or not ASCII letters, digits, `_`, `-`).
    #[error("{what} name {name:?} is not ASCII letters, digits, `_` and `-`")]
    BadName {
        /// `decoder` or `backend`.
        what: &'static str,
        /// The name.
        name: String,
    },
}

/// Builds a decoder from its resolved parameters (a closure registered with
/// [`Registry::register`]).
type DecoderCtor<P> = dyn Fn(&P, &Registry) -> Result<Box<dyn Decoder>, ParamError> + Send + Sync;

/// Builds a backend from its resolved parameters.
type BackendCtor<P> = dyn Fn(&P) -> Box<dyn QpBackend> + Send + Sync;

/// A registered kind with its parameter type erased.
trait Entry<T: ?Sized>: Send + Sync {
    fn resolve(&self, registry: &Registry, table: &toml::Table) -> Result<toml::Table, ParamError>;
    fn build(&self, registry: &Registry, table: &toml::Table) -> Result<Box<T>, ParamError>;
}

struct Typed<P, F: ?Sized> {
    _params: PhantomData<fn() -> P>,
    ctor: Box<F>,
}

fn resolved<P: Params>(registry: &Registry, table: &toml::Table) -> Result<P, ParamError> {
    P::from_table(table)?.resolve(registry)
}

impl<P: Params> Entry<dyn Decoder> for Typed<P, DecoderCtor<P>> {
    fn resolve(&self, registry: &Registry, table: &toml::Table) -> Result<toml::Table, ParamError> {
        Ok(resolved::<P>(registry, table)?.to_table())
    }
    fn build(
        &self,
        registry: &Registry,
        table: &toml::Table,
    ) -> Result<Box<dyn Decoder>, ParamError> {
        (self.ctor)(&resolved::<P>(registry, table)?, registry)
    }
}

impl<P: Params> Entry<dyn QpBackend> for Typed<P, BackendCtor<P>> {
    fn resolve(&self, registry: &Registry, table: &toml::Table) -> Result<toml::Table, ParamError> {
        Ok(resolved::<P>(registry, table)?.to_table())
    }
    fn build(
        &self,
        registry: &Registry,
        table: &toml::Table,
    ) -> Result<Box<dyn QpBackend>, ParamError> {
        Ok((self.ctor)(&resolved::<P>(registry, table)?))
    }
}

/// Named entries in registration order.
struct Entries<T: ?Sized> {
    what: &'static str,
    items: Vec<(String, Box<dyn Entry<T>>)>,
}

impl<T: ?Sized> Entries<T> {
    fn names(&self) -> Vec<&str> {
        self.items.iter().map(|(n, _)| n.as_str()).collect()
    }

    fn get(&self, name: &str) -> Option<&dyn Entry<T>> {
        self.items
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, e)| e.as_ref())
    }

    fn add(&mut self, name: &str, entry: Box<dyn Entry<T>>) -> Result<(), RegistryError> {
        let plain = !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !plain {
            return Err(RegistryError::BadName {
                what: self.what,
                name: name.to_string(),
            });
        }
        if self.get(name).is_some() {
            return Err(RegistryError::Duplicate {
                what: self.what,
                name: name.to_string(),
                registered: self.names().into_iter().map(String::from).collect(),
            });
        }
        self.items.push((name.to_string(), entry));
        Ok(())
    }
}

/// Every decoder kind and QP backend that configs can name.
pub struct Registry {
    decoders: Entries<dyn Decoder>,
    backends: Entries<dyn QpBackend>,
}

impl fmt::Debug for Registry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Registry")
            .field("decoders", &self.decoders.names())
            .field("backends", &self.backends.names())
            .finish()
    }
}

impl Default for Registry {
    fn default() -> Self {
        Self::with_builtins()
    }
}

impl Registry {
    /// A registry with nothing in it.
    pub fn empty() -> Self {
        Registry {
            decoders: Entries {
                what: "decoder",
                items: Vec::new(),
            },
            backends: Entries {
                what: "backend",
                items: Vec::new(),
            },
        }
    }

    /// The built-in decoders (`beam`, `diverse_beam`, `sampling`, `pbs`) and QP backends
    /// (`native`, `clarabel`, `osqp`).
    pub fn with_builtins() -> Self {
        let mut r = Self::empty();
        r.add_builtins().expect("built-in names are distinct");
        r
    }

    fn add_builtins(&mut self) -> Result<(), RegistryError> {
        self.register("beam", |p: &TtSearchParams, _| {
            Ok(Box::new(BeamSearch::new(p)?))
        })?
        .register("diverse_beam", |p: &WithSearch<DiverseParams>, _| {
            Ok(Box::new(DiverseBeam::new(&p.search, &p.own)?))
        })?
        .register("sampling", |p: &SamplingParams, _| {
            Ok(Box::new(Sampling::new(p)?))
        })?
        .register("pbs", |p: &WithSearch<PbsParams>, r| {
            Ok(Box::new(Pbs::new(&p.search, &p.own, r)?))
        })?
        .register_backend("native", NativeParams::build)?
        .register_backend("clarabel", ClarabelParams::build)?
        .register_backend("osqp", OsqpParams::build)?;
        Ok(())
    }

    /// Registers decoder kind `name`: configs with `kind = "name"` resolve their `params` as
    /// `P` ([`Params`]) and `build` makes a decoder from them (once per episode). `build` gets
    /// this registry too, e.g. to build QP backends.
    pub fn register<P: Params>(
        &mut self,
        name: &str,
        build: impl Fn(&P, &Registry) -> Result<Box<dyn Decoder>, ParamError> + Send + Sync + 'static,
    ) -> Result<&mut Self, RegistryError> {
        let entry: Typed<P, DecoderCtor<P>> = Typed {
            _params: PhantomData,
            ctor: Box::new(build),
        };
        self.decoders.add(name, Box::new(entry))?;
        Ok(self)
    }

    /// Registers QP backend `name` (for PBS's `backend` and `retry_backends`), with parameters
    /// `P` and its constructor.
    pub fn register_backend<P: Params>(
        &mut self,
        name: &str,
        build: impl Fn(&P) -> Box<dyn QpBackend> + Send + Sync + 'static,
    ) -> Result<&mut Self, RegistryError> {
        let entry: Typed<P, BackendCtor<P>> = Typed {
            _params: PhantomData,
            ctor: Box::new(build),
        };
        self.backends.add(name, Box::new(entry))?;
        Ok(self)
    }

    /// The registered decoder kinds, in registration order.
    pub fn decoder_kinds(&self) -> Vec<&str> {
        self.decoders.names()
    }

    /// The registered backend names, in registration order.
    pub fn backend_names(&self) -> Vec<&str> {
        self.backends.names()
    }

    fn decoder(&self, kind: &str) -> Result<&dyn Entry<dyn Decoder>, ConfigError> {
        self.decoders
            .get(kind)
            .ok_or_else(|| ConfigError::UnknownDecoder {
                name: kind.to_string(),
                allowed: self
                    .decoders
                    .names()
                    .into_iter()
                    .map(String::from)
                    .collect(),
            })
    }

    fn in_decoder(kind: &str) -> impl FnOnce(ParamError) -> ConfigError + '_ {
        move |error| ConfigError::Param {
            decoder: kind.to_string(),
            error,
        }
    }

    /// The canonical resolved parameters of decoder `kind` from its `params` table: typed,
    /// defaults filled in, checked. This is what a run records, hashes into its id and builds
    /// its decoder from.
    pub fn resolve(&self, kind: &str, params: &toml::Table) -> Result<toml::Table, ConfigError> {
        self.decoder(kind)?
            .resolve(self, params)
            .map_err(Self::in_decoder(kind))
    }

    /// Decoder `kind` built from its `params` (resolved on the way; a resolved table reads back
    /// as itself).
    pub fn build(&self, kind: &str, params: &toml::Table) -> Result<Box<dyn Decoder>, ConfigError> {
        self.decoder(kind)?
            .build(self, params)
            .map_err(Self::in_decoder(kind))
    }

    fn backend(&self, name: &str) -> Result<&dyn Entry<dyn QpBackend>, ParamError> {
        self.backends.get(name).ok_or_else(|| ParamError {
            field: None,
            reason: format!(
                "unknown QP backend {name:?}; registered: {}",
                self.backends.names().join(", ")
            ),
        })
    }

    /// `spec` with its parameters resolved by its backend.
    pub fn resolve_backend(&self, spec: &BackendSpec) -> Result<BackendSpec, ParamError> {
        Ok(BackendSpec {
            name: spec.name.clone(),
            params: self.backend(&spec.name)?.resolve(self, &spec.params)?,
        })
    }

    /// The backend `spec` names, built from its parameters.
    pub fn build_backend(&self, spec: &BackendSpec) -> Result<Box<dyn QpBackend>, ParamError> {
        self.backend(&spec.name)?.build(self, &spec.params)
    }
}

/// Built-in decoder `kind` from its `params` table (through [`Registry::with_builtins`]).
pub fn build_decoder(kind: &str, params: toml::Table) -> Result<Box<dyn Decoder>, ConfigError> {
    Registry::with_builtins().build(kind, &params)
}
