//! The registry: names, defaults (TT's locomotion defaults, the PBS paper's delta and alpha)
//! and the errors for unknown names, unknown fields and bad values.

use decoders::{build_decoder, build_decoder_from_table, ConfigError};

fn table(s: &str) -> toml::Table {
    s.parse().unwrap()
}

#[test]
fn names_and_defaults() {
    assert_eq!(
        decoders::decoder_names(),
        vec!["beam", "diverse_beam", "sampling", "pbs"]
    );
    for name in ["beam", "diverse_beam", "pbs"] {
        let d = build_decoder(name, toml::Table::new()).unwrap();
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
            "{name}"
        );
        assert_eq!(d.name(), name);
        // TT: cdf_act 0.6 on actions, greedy (k_obs = 1) observations.
        assert_eq!(
            (c.action_filters.len(), c.observation_filters.len()),
            (1, 1)
        );
    }
    let p = decoders::pbs::PbsParams::default();
    assert_eq!((p.delta, p.alpha), (1.0, 0.1));
    let d = build_decoder_from_table(table(
        "name = \"pbs\"\nalpha = 0.01\ndelta = 0.01\nbackend = \"clarabel\"\nselect = \"max_mean\"",
    ))
    .unwrap();
    assert_eq!(d.name(), "pbs");
}

#[test]
fn errors_name_what_and_why() {
    let e = build_decoder("bem", toml::Table::new()).unwrap_err();
    assert!(matches!(&e, ConfigError::UnknownDecoder { allowed, .. } if allowed.contains(&"beam")));
    let e = build_decoder("beam", table("beam_widht = 3"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("beam_widht") && e.contains("beam_width"), "{e}");
    let e = build_decoder("pbs", table("alpah = 3"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("alpah") && e.contains("alpha"), "{e}");
    let e = build_decoder("pbs", table("backend = \"gurobi\""))
        .unwrap_err()
        .to_string();
    assert!(e.contains("gurobi"), "{e}");
    let e = build_decoder("diverse_beam", table("beam_width = 6\ngroups = 4")).unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::Value {
                field: "groups",
                ..
            }
        ),
        "{e}"
    );
    let e = build_decoder("beam", table("cdf_act = 1.5")).unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::Value {
                field: "cdf_act",
                ..
            }
        ),
        "{e}"
    );
    let e = build_decoder("beam", table("k_act = \"nope\""))
        .unwrap_err()
        .to_string();
    assert!(e.contains("none"), "{e}");
    let e = build_decoder("sampling", table("n_expand = 2"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("n_expand") && e.contains("samples"), "{e}");
    assert!(matches!(
        build_decoder_from_table(toml::Table::new()),
        Err(ConfigError::MissingName { .. })
    ));
}
