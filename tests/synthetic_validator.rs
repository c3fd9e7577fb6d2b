//! The synthetic workload's parameter rules (`experiments::synthetic::SyntheticDecoders`) against
//! the real ones: the decoders registry, which `pbs` resolves configs with (as
//! `src/runner/validators.rs` does). For every key the synthetic validator knows,
//! each probe value must be accepted by both or rejected by both; its synthetic-only keys must
//! be unknown to the registry.

use decoders::Registry;
use experiments::synthetic::{SyntheticDecoders, SYNTHETIC_ONLY_KEYS};
use experiments::DecoderValidator;

/// Probe values: in and out of every rule's range, of every TOML type the rules tell apart.
const PROBES: &[&str] = &[
    "0",
    "1",
    "4",
    "-1",
    "0.0",
    "-0.0",
    "1e-9",
    "-1e-9",
    "0.5",
    "1.0",
    "1.5",
    "10.0",
    "inf",
    "-inf",
    "nan",
    "\"native\"",
    "\"clarabel\"",
    "\"osqp\"",
    "\"Native\"",
    "\"gurobi\"",
    "\"none\"",
    "true",
];

fn table(key: &str, value: &str) -> toml::Table {
    format!("{key} = {value}")
        .parse()
        .expect("probe TOML parses")
}

fn synthetic_accepts(kind: &str, t: &toml::Table) -> bool {
    SyntheticDecoders.resolve(kind, t).is_ok()
}

fn registry_accepts(kind: &str, t: &toml::Table) -> bool {
    Registry::with_builtins().resolve(kind, t).is_ok()
}

#[test]
fn synthetic_kinds_are_registered_decoders() {
    for kind in SyntheticDecoders.kinds() {
        assert!(
            registry_accepts(&kind, &toml::Table::new()),
            "{kind} is not a real decoder"
        );
    }
}

#[test]
fn synthetic_rules_agree_with_the_registry() {
    for kind in SyntheticDecoders.kinds() {
        for key in SyntheticDecoders::keys(&kind) {
            if SYNTHETIC_ONLY_KEYS.contains(key) {
                continue;
            }
            let mut accepted = 0;
            for value in PROBES {
                let t = table(key, value);
                let (synthetic, real) = (synthetic_accepts(&kind, &t), registry_accepts(&kind, &t));
                assert_eq!(
                    synthetic, real,
                    "{kind}: `{key} = {value}`: synthetic accepts {synthetic}, registry {real}"
                );
                accepted += usize::from(real);
            }
            assert!(
                accepted > 0,
                "{kind}.{key}: no probe is valid, the probes miss it"
            );
        }
    }
}

#[test]
fn synthetic_only_keys_are_unknown_to_the_registry() {
    for kind in SyntheticDecoders.kinds() {
        for key in SyntheticDecoders::keys(&kind) {
            if !SYNTHETIC_ONLY_KEYS.contains(key) {
                continue;
            }
            for value in PROBES {
                let t = table(key, value);
                assert!(!registry_accepts(&kind, &t), "{kind}: `{key} = {value}`");
            }
        }
    }
}

/// The two cases the rules once disagreed on: PBS's `delta = 0` (no risk term) is valid, and
/// `width` is not a parameter of any decoder (TT's is `beam_width`).
#[test]
fn delta_zero_and_width_get_the_same_verdict() {
    let zero = table("delta", "0.0");
    assert!(registry_accepts("pbs", &zero) && synthetic_accepts("pbs", &zero));
    for kind in SyntheticDecoders.kinds() {
        let width = table("width", "4");
        assert!(!registry_accepts(&kind, &width), "{kind}");
        assert!(!synthetic_accepts(&kind, &width), "{kind}");
    }
}
