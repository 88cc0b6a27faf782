//! Config validation: invalid configs are refused with the offending field named.

use coalition_worker::sim::{
    ACT_DIM, Layout, ObsLayout, SimConfig, SimError, TargetSelection, VecSim,
};

fn field_of(cfg: SimConfig) -> String {
    match VecSim::new(cfg, 1) {
        Err(SimError::Config(e)) => e.field().to_string(),
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("invalid config accepted"),
    }
}

#[test]
fn default_config_is_valid() {
    SimConfig::default().validate().expect("default valid");
}

#[test]
fn invalid_fields_are_named() {
    let mut c = SimConfig::default();
    c.reward.ugv_step = f32::NAN;
    assert_eq!(field_of(c), "reward.ugv_step");

    let mut c = SimConfig::default();
    c.reward.final_reward = f32::INFINITY;
    assert_eq!(field_of(c), "reward.final_reward");

    let c = SimConfig {
        max_targets: 1,
        targets: TargetSelection::Random { low: 1, high: 1 },
        ..SimConfig::default()
    };
    assert_eq!(field_of(c), "max_targets");

    let c = SimConfig {
        coalitions: 0,
        ..SimConfig::default()
    };
    assert_eq!(field_of(c), "coalitions");

    let mut c = SimConfig::default();
    c.ugv.half_extents[0] = -0.4;
    assert_eq!(field_of(c), "ugv.half_extents[0]");

    let mut c = SimConfig::default();
    c.sensors.range = -1.0;
    assert_eq!(field_of(c), "sensors.range");

    let c = SimConfig {
        targets: TargetSelection::Fixed {
            positions: vec![[0.0, 0.0, 30.0]],
        },
        ..SimConfig::default()
    };
    assert_eq!(field_of(c), "targets.positions[0].z");
}

#[test]
fn error_message_says_the_allowed_range() {
    let mut c = SimConfig::default();
    c.battery.capacity_s = -3.0;
    let e = c.validate().unwrap_err();
    assert_eq!(e.field(), "battery.capacity_s");
    let msg = e.to_string();
    assert!(
        msg.contains("battery.capacity_s") && msg.contains("[0.05, 100000]"),
        "{msg}"
    );
}

#[test]
fn unknown_layout_and_unknown_fields_are_refused_by_name() {
    let e = SimConfig::from_toml_str("layout = \"maze\"\n").unwrap_err();
    assert_eq!(e.field(), "layout", "{e}");
    let e = SimConfig::from_toml_str("coalitons = 3\n").unwrap_err();
    assert!(e.to_string().contains("coalitons"), "{e}");
    let e = SimConfig::from_toml_str("[reward]\nugv_step = \"cheap\"\n").unwrap_err();
    assert_eq!(e.field(), "reward.ugv_step", "{e}");
    let e = SimConfig::from_toml_str("[reward]\nugv_step = -1e9\n").unwrap_err();
    assert_eq!(e.field(), "reward.ugv_step", "{e}");
    let e = "maze".parse::<Layout>().unwrap_err();
    assert_eq!(e.field(), "layout");
    let ok = SimConfig::from_toml_str(
        "layout = \"complex\"\ncoalitions = 5\n[reward]\nugv_step = -0.2\n[targets]\nkind = \"scenario\"\nscenario = \"c\"\n",
    )
    .expect("valid toml");
    assert_eq!(ok.layout, Layout::Complex);
    assert_eq!(ok.coalitions, 5);
    assert_eq!(ok.reward.ugv_step, -0.2);
    assert_eq!(ok.reward.uav_step, -0.6, "unset fields keep their defaults");
}

#[test]
fn obs_size_matches_the_documented_formula() {
    for (rg, ra, k, coalitions, worlds) in [(8, 8, 4, 1, 1), (0, 0, 2, 2, 3), (12, 5, 7, 5, 2)] {
        let mut cfg = SimConfig {
            max_targets: k,
            coalitions,
            ..SimConfig::default()
        };
        cfg.sensors.ugv_rays = rg;
        cfg.sensors.uav_rays_per_ring = ra;
        let s = VecSim::new(cfg.clone(), worlds).expect("valid");
        let formula = 5 * rg + 4 + 15 * ra + 10 + 9 * k;
        assert_eq!(s.obs_dim(), formula);
        assert_eq!(ObsLayout::from_config(&cfg).dim(), formula);
        assert_eq!(s.act_dim(), ACT_DIM);
        assert_eq!(s.act_dim(), 5);
        assert_eq!(s.num_agents(), worlds * coalitions);
    }
    assert_eq!(VecSim::new(SimConfig::default(), 1).unwrap().obs_dim(), 210);
}
