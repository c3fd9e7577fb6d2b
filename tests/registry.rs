//! The framework as a library: a user's decoder and QP backend registered at run time are
//! named in TOML like the built-ins (errors list them at `file:line:col`), one configuration
//! has one run id however its params are spelt, and docs/config-reference.md lists what the
//! built-in registry holds.

use std::path::{Path, PathBuf};

use decoders::config::TtSearchParams;
use decoders::{BeamSearch, Extension, ParamError, Params, Registry, WithSearch};
use experiments::synthetic::SyntheticModels;
use experiments::{ConfigError, Experiment, Validators};
use pbs::runner::RegistryValidator;
use portfolio::{NativeBackend, Portfolio, PortfolioProblem, QpBackend, SolveError};
use serde::{Deserialize, Serialize};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// A user's decoder: TT's beam search with one extra (checked) field.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct Tilt {
    tilt: f64,
}

impl Extension for Tilt {
    fn resolve(self, _: &TtSearchParams, _: &Registry) -> Result<Self, ParamError> {
        if !self.tilt.is_finite() {
            return Err(ParamError::field("tilt", "must be finite"));
        }
        Ok(self)
    }
}

/// A user's backend: the native solver under another name, with a parameter.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct MineParams {
    note: String,
}

impl Params for MineParams {}

struct Mine(NativeBackend);

impl QpBackend for Mine {
    fn name(&self) -> &'static str {
        "mine"
    }
    fn solve(&self, problem: &PortfolioProblem) -> Result<Portfolio, SolveError> {
        self.0.solve(problem)
    }
}

fn user_registry() -> Registry {
    let mut r = Registry::with_builtins();
    r.register("tilted_beam", |p: &WithSearch<Tilt>, _| {
        Ok(Box::new(BeamSearch::new(&p.search)?))
    })
    .unwrap()
    .register_backend("mine", |_: &MineParams| {
        Box::new(Mine(NativeBackend::default()))
    })
    .unwrap();
    r
}

/// A scratch directory with a synthetic HalfCheetah model (`model.json` naming its env, as
/// `experiments::synthetic::SyntheticModels` checks) and `config.toml` holding `decoders`.
fn config(name: &str, decoders: &str) -> (PathBuf, String) {
    let dir = Path::new(ROOT).join("target/registry-tests").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("hc")).unwrap();
    std::fs::write(dir.join("hc/model.json"), r#"{"env": "HalfCheetah-v5"}"#).unwrap();
    let text = format!(
        "name = \"reg\"\noutput = \"out\"\nepisode_length = 10\nseeds = [0, 1]\n\n\
         [[env]]\nid = \"HalfCheetah-v5\"\nmodel = \"hc\"\n\n{decoders}"
    );
    let path = dir.join("config.toml");
    std::fs::write(&path, &text).unwrap();
    (path, text)
}

fn load(registry: &Registry, path: &Path) -> Result<Experiment, ConfigError> {
    experiments::load(
        path,
        Validators {
            decoders: &RegistryValidator(registry),
            models: &SyntheticModels,
        },
    )
}

/// The `file:line:col: ` prefix of the value `needle` in `text`.
fn at(path: &Path, text: &str, needle: &str) -> String {
    let offset = text.find(needle).expect("needle in the config");
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = offset - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    format!("{}:{line}:{col}: ", path.display())
}

#[test]
fn one_configuration_has_one_run_id() {
    // Compared across spellings of PBS's defaults (delta 1, alpha 0.1): the same runs, the
    // same ids; a different delta gives other ids.
    let registry = Registry::with_builtins();
    let ids = |name: &str, params: &str| -> Vec<String> {
        let (path, _) = config(
            name,
            &format!("[[decoder]]\nname = \"pbs\"\nkind = \"pbs\"\nparams = {params}\n"),
        );
        let exp = load(&registry, &path).unwrap();
        experiments::expand(&exp)
            .into_iter()
            .map(|r| r.run_id)
            .collect()
    };
    let first = ids("spelt-0", "{}");
    assert_eq!(first.len(), 2);
    for (i, params) in [
        "{ delta = 1 }",
        "{ delta = 1.0 }",
        "{ delta = 1.0, alpha = 0.1 }",
    ]
    .iter()
    .enumerate()
    {
        assert_eq!(ids(&format!("spelt-{}", i + 1), params), first, "{params}");
    }
    let other = ids("spelt-other", "{ delta = 2 }");
    assert!(other.iter().all(|id| !first.contains(id)));
}

#[test]
fn a_users_decoder_and_backend_run_from_toml() {
    let registry = user_registry();
    let decoders =
        "[[decoder]]\nname = \"mine\"\nkind = \"tilted_beam\"\nparams = { tilt = 2 }\n\n\
                    [[decoder]]\nname = \"pbs\"\nkind = \"pbs\"\nparams = { backend = \"mine\" }\n";
    let (path, _) = config("user", decoders);
    let exp = load(&registry, &path).unwrap();
    let runs = experiments::expand(&exp);
    let mine = runs
        .iter()
        .find(|r| r.decoder_kind == "tilted_beam")
        .unwrap();
    assert_eq!(mine.params["tilt"], toml::Value::Float(2.0));
    assert_eq!(mine.params["horizon"].as_integer(), Some(15));
    registry.build(&mine.decoder_kind, &mine.params).unwrap();
    let pbs = runs.iter().find(|r| r.decoder_kind == "pbs").unwrap();
    assert_eq!(pbs.params["backend"]["name"].as_str(), Some("mine"));
    registry.build("pbs", &pbs.params).unwrap();
    // The built-in registry knows neither.
    assert!(load(&Registry::with_builtins(), &path).is_err());
}

#[test]
fn the_command_line_runs_with_the_users_registry() {
    // `pbs toy` solves the paper's example with every registered backend, the user's too; an
    // unknown subcommand is an error, not an exit.
    pbs::cli::run_args(&user_registry(), ["pbs", "toy"]).unwrap();
    assert!(pbs::cli::run_args(&user_registry(), ["pbs", "no-such-command"]).is_err());
}

#[test]
fn unknown_names_list_the_users_too() {
    // Compared against the position of the offending value in the file we wrote.
    let registry = user_registry();
    let (path, text) = config(
        "unknown-kind",
        "[[decoder]]\nname = \"x\"\nkind = \"tilted_bean\"\n",
    );
    let e = load(&registry, &path).unwrap_err().to_string();
    assert!(e.starts_with(&at(&path, &text, "\"tilted_bean\"")), "{e}");
    for kind in registry.decoder_kinds() {
        assert!(e.contains(kind), "{kind} not listed: {e}");
    }
    let (path, text) = config(
        "unknown-backend",
        "[[decoder]]\nname = \"pbs\"\nkind = \"pbs\"\nparams = { retry_backends = [\"mien\"] }\n",
    );
    let e = load(&registry, &path).unwrap_err().to_string();
    assert!(e.starts_with(&at(&path, &text, "\"mien\"")), "{e}");
    assert!(
        e.contains("`retry_backends[0]`") && e.contains("mine"),
        "{e}"
    );
    let (path, text) = config(
        "bad-user-param",
        "[[decoder]]\nname = \"t\"\nkind = \"tilted_beam\"\nparams = { tilt = \"much\" }\n",
    );
    let e = load(&registry, &path).unwrap_err().to_string();
    assert!(e.starts_with(&at(&path, &text, "\"much\"")), "{e}");
    assert!(e.contains("`tilt`") && e.contains("f64"), "{e}");
}

/// The backticked names of the `decoder.kind` row's "allowed" column in
/// docs/config-reference.md's key table, and of its line "Built-in QP backends: ...".
fn documented() -> (Vec<String>, Vec<String>) {
    let doc = std::fs::read_to_string(Path::new(ROOT).join("docs/config-reference.md")).unwrap();
    let names = |text: &str| -> Vec<String> {
        text.split('`')
            .skip(1)
            .step_by(2)
            .map(String::from)
            .collect()
    };
    let row = doc
        .lines()
        .find(|l| l.starts_with("| `decoder.kind` |"))
        .expect("a decoder.kind row");
    let backends = doc
        .lines()
        .find_map(|l| l.strip_prefix("Built-in QP backends:"))
        .expect("a line of built-in QP backends");
    (names(row.split('|').nth(4).unwrap()), names(backends))
}

#[test]
fn the_config_reference_lists_the_built_in_registry() {
    // Compared against the registry itself.
    let r = Registry::with_builtins();
    let (kinds, backends) = documented();
    assert_eq!(kinds, r.decoder_kinds());
    assert_eq!(backends, r.backend_names());
}
