//! The registry and the experiment files. Compared against what a config writes
//! (`kind = "stochastic_beam"` resolves to TT's search fields and nothing else; an unknown
//! field is refused by name), against the built-in names (registering `stochastic_beam` a
//! second time is a duplicate), and against the stock `dry-run` of the framework's command line,
//! which loads and validates `experiment.toml` and `ci.toml` with this crate's registry.

use decoders::RegistryError;

#[test]
fn stochastic_beam_resolves_tt_search_parameters_only() {
    let registry = stochastic_beam::registry().unwrap();
    let written: toml::Table = "horizon = 5\nbeam_width = 32".parse().unwrap();
    let resolved = registry.resolve("stochastic_beam", &written).unwrap();
    let tt = registry.resolve("beam", &written).unwrap();
    assert_eq!(resolved, tt);
    let e = registry
        .resolve("stochastic_beam", &"kappa = 1".parse().unwrap())
        .unwrap_err();
    assert!(e.to_string().contains("`kappa`: unknown parameter"), "{e}");
    registry.build("stochastic_beam", &resolved).unwrap();
}

#[test]
fn a_second_registration_is_a_duplicate() {
    let mut registry = stochastic_beam::registry().unwrap();
    let e = registry
        .register(
            "stochastic_beam",
            |p: &decoders::WithSearch<stochastic_beam::SbsParams>, _| {
                Ok(Box::new(stochastic_beam::StochasticBeam::new(p)?))
            },
        )
        .unwrap_err();
    assert!(matches!(e, RegistryError::Duplicate { .. }), "{e}");
}

#[test]
fn the_experiment_files_validate() {
    let registry = stochastic_beam::registry().unwrap();
    for file in ["experiment.toml", "ci.toml"] {
        let path = format!("{}/{file}", env!("CARGO_MANIFEST_DIR"));
        pbs::cli::run_args(&registry, ["pbs-sbs", "dry-run", path.as_str()])
            .unwrap_or_else(|e| panic!("{file}: {e:#}"));
    }
}
