//! Validation refuses bad configs and names the field; specs round-trip through TOML.

use coalition_worker::rl::{Algorithm, ExperimentConfig};
use coalition_worker::sim::SpawnSelection;

fn field_of(cfg: &ExperimentConfig) -> String {
    cfg.validate()
        .expect_err("must be refused")
        .field()
        .to_string()
}

#[test]
fn defaults_are_valid_and_documented_values() {
    let c = ExperimentConfig::default();
    c.validate().unwrap();
    assert_eq!(c.algorithm, Algorithm::Iadrl);
    assert_eq!(c.beta, 0.1);
    assert_eq!(
        (c.networks.policy.layers, c.networks.policy.units),
        (3, 512)
    );
    assert_eq!(
        (c.networks.critic.layers, c.networks.critic.units),
        (3, 512)
    );
    assert_eq!(
        (
            c.networks.discriminator.layers,
            c.networks.discriminator.units
        ),
        (2, 128)
    );
}

#[test]
fn the_name_limit_counts_characters_not_bytes() {
    // 100 two-byte characters (200 bytes) are within "1 to 128 characters"; 129 are not.
    let mut c = ExperimentConfig {
        name: "é".repeat(100),
        ..Default::default()
    };
    c.validate().unwrap();
    c.name = "é".repeat(129);
    assert_eq!(field_of(&c), "name");
}

#[test]
fn dagger_rows_need_a_bc_loss() {
    let mut c = ExperimentConfig::default();
    c.bc.dagger_rows = 1000;
    // IADRL without the BC term has no loss to feed the labels to.
    assert_eq!(field_of(&c), "bc.dagger_rows");
    c.bc.regularization = 1.0;
    c.validate().unwrap();
    c.algorithm = coalition_worker::rl::Algorithm::Ppo;
    c.bc.regularization = 0.0;
    assert_eq!(field_of(&c), "bc.dagger_rows");
    c.algorithm = coalition_worker::rl::Algorithm::Bc;
    c.validate().unwrap();
}

#[test]
fn bad_values_name_their_field() {
    let mut c = ExperimentConfig::default();
    c.ppo.clip_coef = 0.0;
    assert_eq!(field_of(&c), "ppo.clip_coef");
    let msg = c.validate().unwrap_err().to_string();
    assert!(
        msg.contains("ppo.clip_coef") && msg.contains("(0, 1]"),
        "{msg}"
    );

    let c = ExperimentConfig {
        beta: 1.5,
        ..Default::default()
    };
    assert_eq!(field_of(&c), "beta");

    let mut c = ExperimentConfig::default();
    c.ppo.gamma = f64::NAN;
    assert_eq!(field_of(&c), "ppo.gamma");

    let mut c = ExperimentConfig::default();
    c.networks.critic.units = 0;
    assert_eq!(field_of(&c), "networks.critic.units");

    let mut c = ExperimentConfig::default();
    c.discriminator.gradient_penalty = -1.0;
    assert_eq!(field_of(&c), "discriminator.gradient_penalty");

    let c = ExperimentConfig {
        num_worlds: 0,
        ..Default::default()
    };
    assert_eq!(field_of(&c), "num_worlds");

    let mut c = ExperimentConfig::default();
    c.ppo.num_minibatches = 1_000_000;
    assert_eq!(field_of(&c), "ppo.num_minibatches");

    // The simulator's own validation, prefixed with `env.`.
    let mut c = ExperimentConfig::default();
    c.env.reward.ugv_step = f32::INFINITY;
    assert_eq!(field_of(&c), "env.reward.ugv_step");
    let mut c = ExperimentConfig::default();
    c.env.coalitions = 0;
    assert_eq!(field_of(&c), "env.coalitions");

    // The warm start and the log-σ schedule.
    let mut c = ExperimentConfig {
        algorithm: Algorithm::Ppo,
        ..Default::default()
    };
    c.bc.pretrain_updates = 10;
    assert_eq!(field_of(&c), "bc.pretrain_updates");
    let mut c = ExperimentConfig::default();
    c.ppo.final_log_std = Some(-9.0);
    assert_eq!(field_of(&c), "ppo.final_log_std");

    // A fixed spawn: one coalition, on free floor.
    let mut c = ExperimentConfig::default();
    c.env.spawn = SpawnSelection::Fixed { x: -7.0, y: -2.6 };
    assert!(c.validate().is_ok());
    c.env.coalitions = 2;
    assert_eq!(field_of(&c), "env.spawn.kind");
    c.env.coalitions = 1;
    c.env.spawn = SpawnSelection::Fixed { x: -10.0, y: -5.5 }; // inside a rack row
    let msg = c.validate().unwrap_err().to_string();
    assert!(msg.contains("env.spawn.x") && msg.contains("rack"), "{msg}");
}

#[test]
fn toml_specs_round_trip_and_refuse_unknown_fields() {
    let mut c = ExperimentConfig {
        algorithm: Algorithm::Gail,
        ..Default::default()
    };
    c.ppo.rollout_steps = 64;
    c.env.coalitions = 5;
    let s = c.to_toml_string();
    let back = ExperimentConfig::from_toml_str(&s).unwrap();
    assert_eq!(back, c);

    let partial =
        ExperimentConfig::from_toml_str("algorithm = \"ppo\"\n[ppo]\nclip_coef = 0.1\n").unwrap();
    assert_eq!(partial.algorithm, Algorithm::Ppo);
    assert_eq!(partial.ppo.clip_coef, 0.1);
    assert_eq!(partial.ppo.gamma, 0.99);

    let e = ExperimentConfig::from_toml_str("[ppo]\nclip_coeff = 0.1\n").unwrap_err();
    assert!(e.to_string().contains("clip_coeff"), "{e}");
    let e = ExperimentConfig::from_toml_str("algorithm = \"sac\"\n").unwrap_err();
    assert_eq!(e.field(), "algorithm");
    let e = ExperimentConfig::from_toml_str("[ppo]\nclip_coef = 2.0\n").unwrap_err();
    assert_eq!(e.field(), "ppo.clip_coef");
}

#[test]
fn shipped_specs_parse_and_validate() {
    for (name, text) in [
        ("quick", include_str!("../../../specs/quick.toml")),
        ("paper", include_str!("../../../specs/paper.toml")),
        (
            "paper-dagger",
            include_str!("../../../specs/paper-dagger.toml"),
        ),
    ] {
        let c = ExperimentConfig::from_toml_str(text).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(c.name, name);
        assert_eq!(c.algorithm, Algorithm::Iadrl);
    }
    let paper = ExperimentConfig::from_toml_str(include_str!("../../../specs/paper.toml")).unwrap();
    assert_eq!(paper.env.coalitions, 5);
    assert_eq!(
        (paper.networks.policy.layers, paper.networks.policy.units),
        (3, 512)
    );
}
