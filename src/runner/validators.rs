//! The config-time checks of `experiments` implemented over the real crates: decoder kinds and
//! parameters through the decoders registry, environment ids and model layouts through
//! locomotion and tt-model. Everything a config can get wrong is caught here, before any episode.

use std::path::Path;

use decoders::{ConfigError, Registry};
use experiments::{DecoderValidator, EnvModelChecker, ModelInfo, ModelRuntime, ParamError};
use locomotion::EnvId;
use tt_model::ModelMetadata;

use super::models::LoadedModel;

/// The config loader's view of a [`Registry`]: its decoder kinds, and each kind's parameters
/// resolved (typed, defaults filled in, checked) by the registry.
#[derive(Debug, Clone, Copy)]
pub struct RegistryValidator<'a>(pub &'a Registry);

impl DecoderValidator for RegistryValidator<'_> {
    fn kinds(&self) -> Vec<String> {
        self.0
            .decoder_kinds()
            .into_iter()
            .map(String::from)
            .collect()
    }

    fn resolve(&self, kind: &str, params: &toml::Table) -> Result<toml::Table, ParamError> {
        self.0.resolve(kind, params).map_err(param_error)
    }
}

/// A registry error as the config loader's [`ParamError`], with the field it names.
fn param_error(e: ConfigError) -> ParamError {
    match e {
        ConfigError::Param { error, .. } => ParamError {
            field: error.field,
            message: error.reason,
        },
        other => ParamError {
            field: None,
            message: other.to_string(),
        },
    }
}

/// Checks environment ids against locomotion's registry and a model directory's layout against
/// its environment; the model is loaded once on the experiment's runtime (files, checksums, and
/// for ONNX Runtime the graphs' probe run) to take its hash, so a model the runtime cannot run
/// (a format 3 model on the native runtime) is refused before any episode.
#[derive(Debug, Default, Clone, Copy)]
pub struct ModelChecker;

impl EnvModelChecker for ModelChecker {
    fn env_ids(&self) -> Vec<String> {
        EnvId::ALL.iter().map(|id| id.to_string()).collect()
    }

    fn check(&self, env: &str, model: &Path, runtime: ModelRuntime) -> Result<ModelInfo, String> {
        let id: EnvId = env.parse().map_err(|e| format!("{e}"))?;
        let meta_path = model.join("model.json");
        if !meta_path.is_file() {
            return Err(format!(
                "{} does not exist: {} is not an exported model (docs/model-format.md)",
                meta_path.display(),
                model.display()
            ));
        }
        let meta = ModelMetadata::load(&meta_path).map_err(|e| e.to_string())?;
        check_layout(id, &meta, model)?;
        let loaded = LoadedModel::load(model, runtime, 1)?;
        Ok(ModelInfo {
            hash: loaded.model_hash().to_string(),
        })
    }
}

/// The model's observation and action sizes (and env id, when its metadata records one) must
/// be the environment's.
fn check_layout(id: EnvId, meta: &ModelMetadata, model: &Path) -> Result<(), String> {
    let (k, m) = (id.observation_dim(), id.action_dim());
    if meta.observation_dim != k || meta.action_dim != m {
        return Err(format!(
            "model {} has observation_dim {} and action_dim {}, but {id} has observation_dim {k} \
             and action_dim {m}",
            model.display(),
            meta.observation_dim,
            meta.action_dim
        ));
    }
    if let Some(recorded) = &meta.env {
        // Ids like "HalfCheetah-v5" compare by family (v4 and v5 share dynamics); D4RL names
        // like "halfcheetah-medium-v2" (converted TT checkpoints) by their family prefix.
        let same_family = match recorded.parse::<EnvId>() {
            Ok(r) => r.family == id.family,
            Err(_) => recorded
                .to_ascii_lowercase()
                .starts_with(&id.family.name().to_ascii_lowercase()),
        };
        if !same_family {
            return Err(format!(
                "model {} was trained for {recorded:?}, not for {id}",
                model.display()
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registry_errors_name_their_field() {
        // Compared against the decoders registry's own resolution of the same tables.
        let registry = Registry::with_builtins();
        let v = RegistryValidator(&registry);
        let bad: toml::Table = toml::from_str("beam_width = 0").unwrap();
        let e = v.resolve("beam", &bad).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("beam_width"), "{e}");
        let unknown: toml::Table = toml::from_str("widht = 3").unwrap();
        let e = v.resolve("beam", &unknown).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("widht"), "{e}");
        let empty = toml::Table::new();
        assert_eq!(
            v.resolve("beam", &empty).unwrap(),
            registry.resolve("beam", &empty).unwrap()
        );
        assert_eq!(v.kinds(), registry.decoder_kinds());
    }

    #[test]
    fn env_ids_are_locomotions() {
        let ids = ModelChecker.env_ids();
        assert_eq!(ids.len(), EnvId::ALL.len());
        assert!(ids.contains(&"HalfCheetah-v5".to_string()));
    }
}
