//! `ExperimentSpec` (protobuf) ⇄ `ExperimentConfig` (the trainer's type), by hand: unset
//! fields keep `ExperimentConfig::default()`'s values, and the result is checked by
//! `ExperimentConfig::validate`, whose error names the field and its allowed range.

use coalition_proto::v1 as pb;
use coalition_worker::rl::{Algorithm, DemoSource, ExperimentConfig, MlpConfig, RewardForm};
use coalition_worker::sim::{Layout, Scenario, SpawnSelection, TargetSelection};

use crate::error::{Error, Result};

/// Assigns an optional proto scalar of the same type.
macro_rules! set {
    ($dst:expr, $src:expr) => {
        if let Some(v) = $src {
            $dst = v;
        }
    };
}

/// Assigns an optional proto `uint32` to a `usize` field.
macro_rules! set_usize {
    ($dst:expr, $src:expr) => {
        if let Some(v) = $src {
            $dst = v as usize;
        }
    };
}

fn enum_value<E: TryFrom<i32>>(field: &str, v: i32) -> Result<E> {
    E::try_from(v).map_err(|_| Error::invalid(field, format!("is not a known value (got {v})")))
}

fn mlp(dst: &mut MlpConfig, src: &Option<pb::MlpSpec>) {
    if let Some(s) = src {
        set_usize!(dst.layers, s.layers);
        set_usize!(dst.units, s.units);
    }
}

fn vec3(dst: &mut [f32; 3], src: &Option<pb::Vec3>) {
    if let Some(v) = src {
        *dst = [v.x, v.y, v.z];
    }
}

/// A validated config and the uploaded dataset it names.
#[derive(Debug, Clone)]
pub struct ParsedSpec {
    /// The effective config (dataset path unset; the worker fills it in).
    pub config: ExperimentConfig,
    /// `dataset.dataset_id`, if set.
    pub dataset_id: Option<String>,
}

/// Largest `spec_toml` accepted, bytes (the paper's spec is ≈ 2 KB).
const MAX_SPEC_TOML: usize = 64 << 10;

/// The spec of `CreateExperimentRequest.spec_toml`: the TOML parsed and validated as
/// `coalition train` does, then the same protobuf spec `coalition submit` would send.
pub fn spec_from_toml(text: &str) -> Result<pb::ExperimentSpec> {
    if text.len() > MAX_SPEC_TOML {
        return Err(Error::invalid(
            "spec_toml",
            format!("at most {MAX_SPEC_TOML} bytes (got {})", text.len()),
        ));
    }
    let c = ExperimentConfig::from_toml_str(text)
        .map_err(|e| Error::invalid(e.field(), e.message()))?;
    if c.dataset.path.is_some() {
        return Err(Error::invalid(
            "dataset.path",
            "names a file on the submitting machine; upload it (UploadDataset) and set `spec.dataset.dataset_id`",
        ));
    }
    Ok(spec_from_config(&c, None))
}

/// Builds and validates the config a spec describes.
pub fn config_from_spec(spec: &pb::ExperimentSpec) -> Result<ParsedSpec> {
    let mut c = ExperimentConfig::default();
    set!(c.name, spec.name.clone());
    c.algorithm = match enum_value::<pb::Algorithm>("algorithm", spec.algorithm)? {
        pb::Algorithm::Unspecified => c.algorithm,
        pb::Algorithm::Iadrl => Algorithm::Iadrl,
        pb::Algorithm::Gail => Algorithm::Gail,
        pb::Algorithm::Ppo => Algorithm::Ppo,
        pb::Algorithm::Bc => Algorithm::Bc,
    };
    set!(c.beta, spec.beta);
    if let Some(e) = &spec.env {
        let d = &mut c.env;
        d.layout = match enum_value::<pb::Layout>("env.layout", e.layout)? {
            pb::Layout::Unspecified => d.layout,
            pb::Layout::Simple => Layout::Simple,
            pb::Layout::Complex => Layout::Complex,
        };
        set_usize!(d.coalitions, e.coalitions);
        set_usize!(d.max_targets, e.max_targets);
        if let Some(t) = e.targets.as_ref().and_then(|t| t.selection.as_ref()) {
            use pb::target_spec::Selection;
            d.targets = match t {
                Selection::Random(r) => TargetSelection::Random {
                    low: r.low as usize,
                    high: r.high as usize,
                },
                Selection::Fixed(f) => TargetSelection::Fixed {
                    positions: f.positions.iter().map(|p| [p.x, p.y, p.z]).collect(),
                },
                Selection::Scenario(s) => TargetSelection::Scenario {
                    scenario: match enum_value::<pb::Scenario>("env.targets.scenario", *s)? {
                        pb::Scenario::Unspecified => {
                            return Err(Error::invalid(
                                "env.targets.scenario",
                                "must be one of SCENARIO_A, SCENARIO_B, SCENARIO_C, SCENARIO_D (got unspecified)",
                            ));
                        }
                        pb::Scenario::A => Scenario::A,
                        pb::Scenario::B => Scenario::B,
                        pb::Scenario::C => Scenario::C,
                        pb::Scenario::D => Scenario::D,
                    },
                },
                Selection::PathTest(_) => TargetSelection::PathTest,
            };
        }
        if let Some(sp) = e.spawn.as_ref().and_then(|s| s.selection.as_ref()) {
            use pb::spawn_spec::Selection;
            d.spawn = match sp {
                Selection::Random(_) => SpawnSelection::Random,
                Selection::Fixed(p) => SpawnSelection::Fixed { x: p.x, y: p.y },
            };
        }
        set_usize!(d.max_steps, e.max_steps);
        set!(d.dt, e.dt);
        set_usize!(d.substeps, e.substeps);
        if let Some(r) = &e.reward {
            let t = &mut d.reward;
            set!(t.ugv_step, r.ugv_step);
            set!(t.uav_step, r.uav_step);
            set!(t.ugv_target, r.ugv_target);
            set!(t.uav_bad_target, r.uav_bad_target);
            set!(t.uav_good_target, r.uav_good_target);
            set!(t.uav_obstacle_collision, r.uav_obstacle_collision);
            set!(t.uav_agent_collision, r.uav_agent_collision);
            set!(t.ugv_obstacle_collision, r.ugv_obstacle_collision);
            set!(t.ugv_agent_collision, r.ugv_agent_collision);
            set!(t.final_reward, r.final_reward);
        }
        if let Some(g) = &e.ugv {
            let u = &mut d.ugv;
            set!(u.max_speed, g.max_speed);
            set!(u.max_accel, g.max_accel);
            vec3(&mut u.half_extents, &g.half_extents);
            set!(u.reach_height, g.reach_height);
            set!(u.reach_radius, g.reach_radius);
        }
        if let Some(a) = &e.uav {
            let u = &mut d.uav;
            set!(u.max_speed, a.max_speed);
            set!(u.max_accel, a.max_accel);
            vec3(&mut u.half_extents, &a.half_extents);
            set!(u.reach_radius, a.reach_radius);
            set!(u.dock_radius, a.dock_radius);
            set!(u.dock_max_rel_speed, a.dock_max_rel_speed);
            set!(u.takeoff_threshold, a.takeoff_threshold);
            set!(u.takeoff_speed, a.takeoff_speed);
            set!(u.forced_landing_speed, a.forced_landing_speed);
        }
        if let Some(b) = &e.battery {
            set!(d.battery.capacity_s, b.capacity_s);
            set!(d.battery.recharge_rate, b.recharge_rate);
        }
        if let Some(s) = &e.sensors {
            let x = &mut d.sensors;
            set!(x.enabled, s.enabled);
            set!(x.range, s.range);
            set_usize!(x.ugv_rays, s.ugv_rays);
            set_usize!(x.uav_rays_per_ring, s.uav_rays_per_ring);
            set!(x.uav_ring_elevation_deg, s.uav_ring_elevation_deg);
            set!(x.route_hint, s.route_hint);
        }
        set!(d.record_trajectory, e.record_trajectory);
    }
    if let Some(n) = &spec.networks {
        mlp(&mut c.networks.policy, &n.policy);
        mlp(&mut c.networks.critic, &n.critic);
        mlp(&mut c.networks.discriminator, &n.discriminator);
    }
    if let Some(p) = &spec.ppo {
        let d = &mut c.ppo;
        set!(d.learning_rate, p.learning_rate);
        set!(d.anneal_lr, p.anneal_lr);
        set!(d.gamma, p.gamma);
        set!(d.gae_lambda, p.gae_lambda);
        set!(d.clip_coef, p.clip_coef);
        set!(d.vf_clip_coef, p.vf_clip_coef);
        set!(d.ent_coef, p.ent_coef);
        set!(d.vf_coef, p.vf_coef);
        set!(d.max_grad_norm, p.max_grad_norm);
        set_usize!(d.update_epochs, p.update_epochs);
        set_usize!(d.num_minibatches, p.num_minibatches);
        set_usize!(d.rollout_steps, p.rollout_steps);
        set!(d.norm_adv, p.norm_adv);
        set!(d.norm_reward, p.norm_reward);
        set!(d.obs_clip, p.obs_clip);
        set!(d.obs_var_floor, p.obs_var_floor);
        set!(d.adam_eps, p.adam_eps);
        set!(d.init_log_std, p.init_log_std);
        if p.final_log_std.is_some() {
            d.final_log_std = p.final_log_std;
        }
    }
    if let Some(p) = &spec.discriminator {
        let d = &mut c.discriminator;
        set!(d.learning_rate, p.learning_rate);
        set!(d.gradient_penalty, p.gradient_penalty);
        set_usize!(d.update_epochs, p.update_epochs);
        set_usize!(d.num_minibatches, p.num_minibatches);
        d.reward_form =
            match enum_value::<pb::RewardForm>("discriminator.reward_form", p.reward_form)? {
                pb::RewardForm::Unspecified => d.reward_form,
                pb::RewardForm::Log1mD => RewardForm::Log1mD,
                pb::RewardForm::MlAgents => RewardForm::MlAgents,
            };
    }
    if let Some(b) = &spec.bc {
        set!(c.bc.learning_rate, b.learning_rate);
        set_usize!(c.bc.batch_size, b.batch_size);
        set_usize!(c.bc.updates_per_iteration, b.updates_per_iteration);
        set_usize!(c.bc.pretrain_updates, b.pretrain_updates);
        set!(c.bc.regularization, b.regularization);
        set_usize!(c.bc.dagger_rows, b.dagger_rows);
    }
    let mut dataset_id = None;
    if let Some(d) = &spec.dataset {
        dataset_id = d.dataset_id.clone().filter(|s| !s.is_empty());
        set_usize!(c.dataset.episodes_per_scenario, d.episodes_per_scenario);
        set!(c.dataset.seed, d.seed);
        c.dataset.record = match enum_value::<pb::DemoSource>("dataset.record", d.record)? {
            pb::DemoSource::Unspecified => c.dataset.record,
            pb::DemoSource::Fig4 => DemoSource::Fig4,
            pb::DemoSource::Task => DemoSource::Task,
        };
    }
    set!(c.budget_env_steps, spec.budget_env_steps);
    set!(c.seed, spec.seed);
    set_usize!(c.num_worlds, spec.num_worlds);
    set!(c.eval_interval, spec.eval_interval);
    set_usize!(c.eval_episodes, spec.eval_episodes);
    set!(c.checkpoint_interval, spec.checkpoint_interval);
    c.validate()
        .map_err(|e| Error::invalid(e.field(), e.message()))?;
    Ok(ParsedSpec {
        config: c,
        dataset_id,
    })
}

fn mlp_spec(m: &MlpConfig) -> Option<pb::MlpSpec> {
    Some(pb::MlpSpec {
        layers: Some(m.layers as u32),
        units: Some(m.units as u32),
    })
}

fn vec3_spec(v: &[f32; 3]) -> Option<pb::Vec3> {
    Some(pb::Vec3 {
        x: v[0],
        y: v[1],
        z: v[2],
    })
}

/// The spec of a config, every field set (what `GetExperiment` shows).
pub fn spec_from_config(c: &ExperimentConfig, dataset_id: Option<&str>) -> pb::ExperimentSpec {
    use pb::target_spec::Selection;
    let e = &c.env;
    let targets = match &e.targets {
        TargetSelection::Random { low, high } => Selection::Random(pb::RandomTargets {
            low: *low as u32,
            high: *high as u32,
        }),
        TargetSelection::Fixed { positions } => Selection::Fixed(pb::FixedTargets {
            positions: positions
                .iter()
                .map(|p| pb::Vec3 {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                })
                .collect(),
        }),
        TargetSelection::Scenario { scenario } => Selection::Scenario(match scenario {
            Scenario::A => pb::Scenario::A,
            Scenario::B => pb::Scenario::B,
            Scenario::C => pb::Scenario::C,
            Scenario::D => pb::Scenario::D,
        } as i32),
        TargetSelection::PathTest => Selection::PathTest(true),
    };
    let r = &e.reward;
    let p = &c.ppo;
    let d = &c.discriminator;
    pb::ExperimentSpec {
        name: Some(c.name.clone()),
        algorithm: match c.algorithm {
            Algorithm::Iadrl => pb::Algorithm::Iadrl,
            Algorithm::Gail => pb::Algorithm::Gail,
            Algorithm::Ppo => pb::Algorithm::Ppo,
            Algorithm::Bc => pb::Algorithm::Bc,
        } as i32,
        beta: Some(c.beta),
        env: Some(pb::EnvSpec {
            layout: match e.layout {
                Layout::Simple => pb::Layout::Simple,
                Layout::Complex => pb::Layout::Complex,
            } as i32,
            coalitions: Some(e.coalitions as u32),
            max_targets: Some(e.max_targets as u32),
            targets: Some(pb::TargetSpec {
                selection: Some(targets),
            }),
            spawn: Some(pb::SpawnSpec {
                selection: Some(match e.spawn {
                    SpawnSelection::Random => pb::spawn_spec::Selection::Random(true),
                    SpawnSelection::Fixed { x, y } => {
                        pb::spawn_spec::Selection::Fixed(pb::Vec3 { x, y, z: 0.0 })
                    }
                }),
            }),
            max_steps: Some(e.max_steps as u32),
            dt: Some(e.dt),
            substeps: Some(e.substeps as u32),
            reward: Some(pb::RewardTableSpec {
                ugv_step: Some(r.ugv_step),
                uav_step: Some(r.uav_step),
                ugv_target: Some(r.ugv_target),
                uav_bad_target: Some(r.uav_bad_target),
                uav_good_target: Some(r.uav_good_target),
                uav_obstacle_collision: Some(r.uav_obstacle_collision),
                uav_agent_collision: Some(r.uav_agent_collision),
                ugv_obstacle_collision: Some(r.ugv_obstacle_collision),
                ugv_agent_collision: Some(r.ugv_agent_collision),
                final_reward: Some(r.final_reward),
            }),
            ugv: Some(pb::UgvSpec {
                max_speed: Some(e.ugv.max_speed),
                max_accel: Some(e.ugv.max_accel),
                half_extents: vec3_spec(&e.ugv.half_extents),
                reach_height: Some(e.ugv.reach_height),
                reach_radius: Some(e.ugv.reach_radius),
            }),
            uav: Some(pb::UavSpec {
                max_speed: Some(e.uav.max_speed),
                max_accel: Some(e.uav.max_accel),
                half_extents: vec3_spec(&e.uav.half_extents),
                reach_radius: Some(e.uav.reach_radius),
                dock_radius: Some(e.uav.dock_radius),
                dock_max_rel_speed: Some(e.uav.dock_max_rel_speed),
                takeoff_threshold: Some(e.uav.takeoff_threshold),
                takeoff_speed: Some(e.uav.takeoff_speed),
                forced_landing_speed: Some(e.uav.forced_landing_speed),
            }),
            battery: Some(pb::BatterySpec {
                capacity_s: Some(e.battery.capacity_s),
                recharge_rate: Some(e.battery.recharge_rate),
            }),
            sensors: Some(pb::SensorSpec {
                enabled: Some(e.sensors.enabled),
                range: Some(e.sensors.range),
                ugv_rays: Some(e.sensors.ugv_rays as u32),
                uav_rays_per_ring: Some(e.sensors.uav_rays_per_ring as u32),
                uav_ring_elevation_deg: Some(e.sensors.uav_ring_elevation_deg),
                route_hint: Some(e.sensors.route_hint),
            }),
            record_trajectory: Some(e.record_trajectory),
        }),
        networks: Some(pb::NetworkSpec {
            policy: mlp_spec(&c.networks.policy),
            critic: mlp_spec(&c.networks.critic),
            discriminator: mlp_spec(&c.networks.discriminator),
        }),
        ppo: Some(pb::PpoSpec {
            learning_rate: Some(p.learning_rate),
            anneal_lr: Some(p.anneal_lr),
            gamma: Some(p.gamma),
            gae_lambda: Some(p.gae_lambda),
            clip_coef: Some(p.clip_coef),
            vf_clip_coef: Some(p.vf_clip_coef),
            ent_coef: Some(p.ent_coef),
            vf_coef: Some(p.vf_coef),
            max_grad_norm: Some(p.max_grad_norm),
            update_epochs: Some(p.update_epochs as u32),
            num_minibatches: Some(p.num_minibatches as u32),
            rollout_steps: Some(p.rollout_steps as u32),
            norm_adv: Some(p.norm_adv),
            norm_reward: Some(p.norm_reward),
            obs_clip: Some(p.obs_clip),
            obs_var_floor: Some(p.obs_var_floor),
            adam_eps: Some(p.adam_eps),
            init_log_std: Some(p.init_log_std),
            final_log_std: p.final_log_std,
        }),
        discriminator: Some(pb::DiscriminatorSpec {
            learning_rate: Some(d.learning_rate),
            gradient_penalty: Some(d.gradient_penalty),
            update_epochs: Some(d.update_epochs as u32),
            num_minibatches: Some(d.num_minibatches as u32),
            reward_form: match d.reward_form {
                RewardForm::Log1mD => pb::RewardForm::Log1mD,
                RewardForm::MlAgents => pb::RewardForm::MlAgents,
            } as i32,
        }),
        bc: Some(pb::BcSpec {
            learning_rate: Some(c.bc.learning_rate),
            batch_size: Some(c.bc.batch_size as u32),
            updates_per_iteration: Some(c.bc.updates_per_iteration as u32),
            pretrain_updates: Some(c.bc.pretrain_updates as u32),
            regularization: Some(c.bc.regularization),
            dagger_rows: Some(c.bc.dagger_rows as u32),
        }),
        dataset: Some(pb::DatasetSpec {
            dataset_id: dataset_id.map(str::to_string),
            episodes_per_scenario: Some(c.dataset.episodes_per_scenario as u32),
            seed: Some(c.dataset.seed),
            record: match c.dataset.record {
                DemoSource::Fig4 => pb::DemoSource::Fig4,
                DemoSource::Task => pb::DemoSource::Task,
            } as i32,
        }),
        budget_env_steps: Some(c.budget_env_steps),
        seed: Some(c.seed),
        num_worlds: Some(c.num_worlds as u32),
        eval_interval: Some(c.eval_interval),
        eval_episodes: Some(c.eval_episodes as u32),
        checkpoint_interval: Some(c.checkpoint_interval),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_spec_is_the_default_config() {
        let p = config_from_spec(&pb::ExperimentSpec::default()).unwrap();
        assert_eq!(p.config, ExperimentConfig::default());
        assert_eq!(p.dataset_id, None);
    }

    #[test]
    fn a_full_spec_round_trips_through_the_config() {
        let mut c = ExperimentConfig {
            name: "rt".into(),
            algorithm: Algorithm::Gail,
            beta: 0.3,
            checkpoint_interval: 3,
            ..Default::default()
        };
        c.env.layout = Layout::Complex;
        c.env.coalitions = 3;
        c.env.targets = TargetSelection::Scenario {
            scenario: Scenario::C,
        };
        c.env.reward.final_reward = 12.5;
        c.env.uav.half_extents = [0.3, 0.2, 0.1];
        c.networks.policy.units = 64;
        c.ppo.gamma = 0.9;
        c.discriminator.reward_form = RewardForm::MlAgents;
        c.dataset.seed = 7;
        let spec = spec_from_config(&c, Some("ds_1"));
        let back = config_from_spec(&spec).unwrap();
        assert_eq!(back.config, c);
        assert_eq!(back.dataset_id.as_deref(), Some("ds_1"));
        // A fixed spawn (one coalition only) and task demonstrations survive the trip too.
        c.env.coalitions = 1;
        c.env.spawn = SpawnSelection::Fixed { x: -7.0, y: -2.6 };
        c.dataset.record = DemoSource::Task;
        c.bc.pretrain_updates = 500;
        c.bc.regularization = 3.0;
        c.bc.dagger_rows = 4096;
        c.env.sensors.route_hint = true;
        c.ppo.obs_var_floor = 0.05;
        c.ppo.final_log_std = Some(-2.0);
        let back = config_from_spec(&spec_from_config(&c, None)).unwrap();
        assert_eq!(back.config, c);
    }

    #[test]
    fn a_bad_field_is_named_with_its_range() {
        let spec = pb::ExperimentSpec {
            ppo: Some(pb::PpoSpec {
                clip_coef: Some(5.0),
                ..Default::default()
            }),
            ..Default::default()
        };
        match config_from_spec(&spec) {
            Err(Error::InvalidArgument { field, message }) => {
                assert_eq!(field, "ppo.clip_coef");
                assert!(message.contains("(0, 1]"), "{message}");
            }
            other => panic!("expected InvalidArgument, got {other:?}"),
        }
    }

    #[test]
    fn an_unknown_enum_value_is_refused_naming_the_field() {
        let spec = pb::ExperimentSpec {
            algorithm: 42,
            ..Default::default()
        };
        match config_from_spec(&spec) {
            Err(Error::InvalidArgument { field, .. }) => assert_eq!(field, "algorithm"),
            other => panic!("expected InvalidArgument, got {other:?}"),
        }
    }
}
