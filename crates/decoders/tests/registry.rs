//! The registry: defaults (TT's locomotion defaults, the PBS paper's delta and alpha), the
//! canonical resolved parameters, user registrations, and the errors for unknown names,
//! unknown fields and bad values.

use decoders::backends::BackendSpec;
use decoders::config::TtSearchParams;
use decoders::{
    BeamSearch, ConfigError, Extension, ParamError, Params, Registry, RegistryError, WithSearch,
};
use portfolio::{Portfolio, PortfolioProblem, QpBackend, SolveError};
use serde::{Deserialize, Serialize};

fn table(s: &str) -> toml::Table {
    s.parse().unwrap()
}

fn error(kind: &str, params: &str) -> ParamError {
    match Registry::with_builtins().resolve(kind, &table(params)) {
        Err(ConfigError::Param { decoder, error }) => {
            assert_eq!(decoder, kind);
            error
        }
        other => panic!("{kind} {params:?}: {other:?}"),
    }
}

#[test]
fn tree_decoders_default_to_tts_search() {
    // Compared against TT's locomotion defaults (horizon 15, beam 128, n_expand 2, context 5,
    // discount 0.99, cdf_act 0.6, k_obs 1).
    let r = Registry::with_builtins();
    for kind in r.decoder_kinds().into_iter().filter(|k| *k != "sampling") {
        let d = r.build(kind, &toml::Table::new()).unwrap();
        let c = d.config();
        assert_eq!(
            (
                c.horizon,
                c.beam_width,
                c.n_expand,
                c.max_context_transitions,
                c.discount
            ),
            (15, 128, 2, 5, 0.99),
            "{kind}"
        );
        assert_eq!(d.name(), kind);
        assert_eq!(
            (c.action_filters.len(), c.observation_filters.len()),
            (1, 1)
        );
    }
    let pbs = r.resolve("pbs", &toml::Table::new()).unwrap();
    assert_eq!(
        (pbs["delta"].as_float(), pbs["alpha"].as_float()),
        (Some(1.0), Some(0.1))
    );
}

#[test]
fn resolved_params_are_canonical() {
    // Four spellings of PBS's defaults resolve to one table; another delta does not.
    let r = Registry::with_builtins();
    let spellings = [
        "",
        "delta = 1",
        "delta = 1.0",
        "delta = 1.0\nalpha = 0.1",
        "backend = \"native\"",
        "backend = { name = \"native\", max_iterations = \"none\" }",
    ];
    let first = r.resolve("pbs", &table(spellings[0])).unwrap();
    for s in spellings {
        assert_eq!(r.resolve("pbs", &table(s)).unwrap(), first, "{s:?}");
    }
    assert_ne!(r.resolve("pbs", &table("delta = 2")).unwrap(), first);
    // Every field is present, options as "none", backends with their parameters.
    assert_eq!(first["k_act"].as_str(), Some("none"));
    assert_eq!(first["delta"], toml::Value::Float(1.0));
    let retry = first["retry_backends"].as_array().unwrap();
    assert_eq!(retry[0]["name"].as_str(), Some("osqp"));
    assert_eq!(retry[0]["max_iterations"].as_integer(), Some(20_000));
    // A resolved table resolves to itself, for every kind.
    for kind in r.decoder_kinds() {
        let once = r.resolve(kind, &toml::Table::new()).unwrap();
        assert_eq!(r.resolve(kind, &once).unwrap(), once, "{kind}");
        r.build(kind, &once).unwrap();
    }
}

#[test]
fn errors_name_the_field_and_why() {
    let e = Registry::with_builtins()
        .resolve("bem", &toml::Table::new())
        .unwrap_err();
    assert!(
        matches!(&e, ConfigError::UnknownDecoder { allowed, .. } if allowed.iter().any(|k| k == "beam")),
        "{e}"
    );
    let e = error("beam", "beam_widht = 3");
    assert_eq!(e.field.as_deref(), Some("beam_widht"));
    assert!(e.reason.contains("beam_width"), "{e}");
    // An unknown field of PBS lists TT's fields and PBS's own.
    let e = error("pbs", "alpah = 3");
    assert_eq!(e.field.as_deref(), Some("alpah"));
    assert!(
        e.reason.contains("alpha") && e.reason.contains("horizon"),
        "{e}"
    );
    let e = error("pbs", "backend = \"gurobi\"");
    assert_eq!(e.field.as_deref(), Some("backend"));
    assert!(
        e.reason.contains("gurobi") && e.reason.contains("osqp"),
        "{e}"
    );
    let e = error(
        "pbs",
        "retry_backends = [\"osqp\", { name = \"osqp\", eps = -1.0 }]",
    );
    assert_eq!(e.field.as_deref(), Some("retry_backends[1].eps"), "{e}");
    let e = error("pbs", "backend = { name = \"osqp\", epz = 1.0 }");
    assert_eq!(e.field.as_deref(), Some("backend.epz"), "{e}");
    let e = error("pbs", "delta = -1");
    assert_eq!(e.field.as_deref(), Some("delta"));
    let e = error("pbs", "delta = \"big\"");
    assert_eq!(e.field.as_deref(), Some("delta"));
    assert!(e.reason.contains("f64"), "{e}");
    let e = error("diverse_beam", "beam_width = 6\ngroups = 4");
    assert_eq!(e.field.as_deref(), Some("groups"));
    let e = error("beam", "cdf_act = 1.5");
    assert_eq!(e.field.as_deref(), Some("cdf_act"));
    let e = error("beam", "k_act = \"nope\"");
    assert_eq!(e.field.as_deref(), Some("k_act"));
    assert!(e.reason.contains("none"), "{e}");
    let e = error("beam", "k_act = -2");
    assert_eq!(e.field.as_deref(), Some("k_act"));
    let e = error("sampling", "n_expand = 2");
    assert_eq!(e.field.as_deref(), Some("n_expand"));
    assert!(e.reason.contains("must be 1"), "{e}");
    // A chain and the shorthand it replaces are not given together.
    let e = error("beam", "action_filters = [{ top_p = 0.9 }]\ncdf_act = 0.5");
    assert_eq!(e.field.as_deref(), Some("cdf_act"));
    assert!(e.reason.contains("not both"), "{e}");
    let e = error("pbs", "observation_filters = [{ cdf = 2.0 }]");
    assert_eq!(e.field.as_deref(), Some("observation_filters[0]"));
    let e = error("beam", "action_filters = [{ top_q = 0.9 }]");
    assert_eq!(e.field.as_deref(), Some("action_filters[0].top_q"));
    assert!(e.reason.contains("top_p"), "{e}");
    let e = error("sampling", "samples = 8\nbeam_width = 8");
    assert_eq!(e.field.as_deref(), Some("samples"));
}

/// One resolved form, and so one run id, per filter configuration however it is written:
/// TT's shorthand, the same chain spelt out, an identity temperature; and sampling's keys
/// before they were shared.
#[test]
fn filter_chains_resolve_to_one_form() {
    let r = Registry::with_builtins();
    let resolve = |kind: &str, p: &str| r.resolve(kind, &table(p)).unwrap();
    for kind in ["beam", "diverse_beam", "pbs"] {
        let tt = resolve(kind, "");
        assert_eq!(tt, resolve(kind, "cdf_act = 0.6"));
        assert_eq!(tt, resolve(kind, "action_filters = [{ cdf = 0.6 }]"));
        assert_eq!(
            tt,
            resolve(
                kind,
                "action_filters = [{ temperature = 1 }, { cdf = 0.6 }]"
            )
        );
        assert_eq!(tt, resolve(kind, "observation_filters = [{ top_k = 1 }]"));
        assert!(!tt.contains_key("action_filters"), "{tt:?}");
        // Another order is another chain (top-k first renormalises over fewer tokens).
        let other = resolve(kind, "action_filters = [{ top_k = 4 }, { cdf = 0.6 }]");
        assert_eq!(other["cdf_act"].as_str(), Some("none"));
        assert_eq!(
            other["action_filters"].as_array().map(Vec::len),
            Some(2),
            "{other:?}"
        );
        // The resolved form reads back to itself.
        assert_eq!(other, r.resolve(kind, &other).unwrap());
    }
    assert_eq!(
        resolve("sampling", "samples = 64\ncdf = 0.6\ntop_k = 5"),
        resolve("sampling", "beam_width = 64\ncdf_act = 0.6\nk_act = 5")
    );
    assert_eq!(
        resolve("sampling", "temperature = 0.5\ntop_p = 0.9"),
        resolve(
            "sampling",
            "action_filters = [{ temperature = 0.5 }, { top_p = 0.9 }]"
        )
    );
    assert_eq!(
        resolve("sampling", "temperature = 1.0"),
        resolve("sampling", "")
    );
}

/// A chain from TOML is the chain the decoder samples with: on the closed-form rule of the
/// decoder tests (action probabilities 0.1, 0.2, 0.32, 0.38), greedy actions (`top_k = 1`)
/// always take action 3, and a temperature near zero before the draw does the same.
#[test]
fn a_configured_chain_is_what_the_decoder_samples_with() {
    use rand::SeedableRng;
    use std::sync::Arc;
    use tt_model::testing::ClosedFormModel;
    let layout = tt_model::Layout {
        observation_dim: 1,
        action_dim: 1,
        vocab_size: 4,
    };
    let rule: tt_model::testing::LogitFn = Arc::new(|_, dim, out: &mut [f32]| {
        for (x, p) in out.iter_mut().zip([0.1f32, 0.2, 0.32, 0.38]) {
            *x = p.ln();
        }
        out[4] = -30.0;
        let _ = dim;
    });
    let heads = decoders::ValueHeads::new(vec![0.5, 1.5, 2.5, 3.5], vec![5.0, 15.0, 25.0, 35.0]);
    let r = Registry::with_builtins();
    for chain in [
        "[{ top_k = 1 }]",
        "[{ temperature = 1e-3 }, { top_p = 0.5 }]",
    ] {
        for kind in ["beam", "sampling", "pbs"] {
            let p = r
                .resolve(
                    kind,
                    &table(&format!(
                        "horizon = 1\nbeam_width = 8\naction_filters = {chain}"
                    )),
                )
                .unwrap();
            let mut d = r.build(kind, &p).unwrap();
            for seed in 0..5 {
                let mut rng = decoders::PlanRng::seed_from_u64(seed);
                let mut model = ClosedFormModel::new(layout, rule.clone());
                let (_, diag) = d.plan(&mut model, &heads, &[0], &mut rng).unwrap();
                assert_eq!(diag.steps[0].effective_beam_width, 1, "{kind} {chain}");
            }
        }
    }
}

/// A user's decoder: beam search whose parameters add one checked field.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct Wide {
    extra_width: usize,
}

impl Extension for Wide {
    fn resolve(self, search: &TtSearchParams, _: &Registry) -> Result<Self, ParamError> {
        if self.extra_width > search.beam_width {
            return Err(ParamError::field("extra_width", "more than beam_width"));
        }
        Ok(self)
    }
}

/// A user's backend: always fails, with one parameter.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct NopeParams {
    why: String,
}

impl Params for NopeParams {}

struct Nope(String);

impl QpBackend for Nope {
    fn name(&self) -> &'static str {
        "nope"
    }
    fn solve(&self, _: &PortfolioProblem) -> Result<Portfolio, SolveError> {
        Err(SolveError::Setup {
            backend: "nope",
            reason: self.0.clone(),
        })
    }
}

fn user_registry() -> Registry {
    let mut r = Registry::with_builtins();
    r.register("wide_beam", |p: &WithSearch<Wide>, _| {
        Ok(Box::new(BeamSearch::new(&p.search)?))
    })
    .unwrap()
    .register_backend("nope", |p: &NopeParams| Box::new(Nope(p.why.clone())))
    .unwrap();
    r
}

#[test]
fn users_register_decoders_and_backends() {
    let r = user_registry();
    assert!(r.decoder_kinds().contains(&"wide_beam"));
    assert!(r.backend_names().contains(&"nope"));
    let t = r
        .resolve("wide_beam", &table("beam_width = 8\nextra_width = 2"))
        .unwrap();
    assert_eq!(t["extra_width"].as_integer(), Some(2));
    assert_eq!(t["horizon"].as_integer(), Some(15));
    let e = r
        .resolve("wide_beam", &table("beam_width = 1\nextra_width = 2"))
        .unwrap_err();
    assert!(e.to_string().contains("`extra_width`"), "{e}");
    // PBS names the user's backend, with its parameters resolved.
    let t = r
        .resolve(
            "pbs",
            &table("backend = { name = \"nope\", why = \"test\" }"),
        )
        .unwrap();
    assert_eq!(t["backend"]["name"].as_str(), Some("nope"));
    let b = r.build_backend(&BackendSpec::named("nope")).unwrap();
    assert_eq!(b.name(), "nope");
    // Without the registration the name is unknown.
    let e = Registry::with_builtins()
        .resolve("pbs", &table("backend = \"nope\""))
        .unwrap_err();
    assert!(e.to_string().contains("unknown QP backend \"nope\""), "{e}");
}

#[test]
fn a_name_registers_once() {
    let mut r = user_registry();
    let e = r
        .register("beam", |p: &TtSearchParams, _| {
            Ok(Box::new(BeamSearch::new(p)?))
        })
        .unwrap_err();
    assert!(
        matches!(&e, RegistryError::Duplicate { what: "decoder", name, .. } if name == "beam"),
        "{e}"
    );
    let e = r
        .register_backend("nope", |p: &NopeParams| Box::new(Nope(p.why.clone())))
        .unwrap_err();
    assert!(
        matches!(&e, RegistryError::Duplicate { what: "backend", name, .. } if name == "nope"),
        "{e}"
    );
    let e = r
        .register("my beam", |p: &TtSearchParams, _| {
            Ok(Box::new(BeamSearch::new(p)?))
        })
        .unwrap_err();
    assert!(matches!(e, RegistryError::BadName { .. }), "{e}");
}
