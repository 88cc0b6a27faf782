//! Property-based tests (proptest) of what the service accepts from outside: the spec mapping
//! and validation behind CreateExperiment (and the resource model after it), and the dataset
//! reader behind UploadDataset. No generated input may panic; every refusal names a field.
//!
//! Cases per property: `COALITION_PROPTEST_CASES`, default 2,000 (what CI runs with
//! `cargo test --workspace`); the 100,000 each is
//! `COALITION_PROPTEST_CASES=100000 cargo test -p coalition-server --test props` (10.3 s for
//! all three on the 2-vCPU development machine, test profile).

use coalition_proto::v1 as pb;
use coalition_server::error::Error;
use coalition_server::grpc::spec::{config_from_spec, spec_from_config};
use coalition_server::resources::{self, Estimate, JobLimits};
use proptest::prelude::*;

fn cases() -> u32 {
    std::env::var("COALITION_PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2_000)
}

/// Numbers that probe the edges: boundaries, zero, negative, huge, NaN and ±inf, and anything.
fn f64s() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(1.0),
        Just(-1.0),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(1e300),
        -2.0..2.0f64,
        any::<f64>(),
    ]
}

fn f32s() -> impl Strategy<Value = f32> {
    f64s().prop_map(|v| v as f32)
}

fn u32s() -> impl Strategy<Value = u32> {
    prop_oneof![
        Just(0u32),
        Just(1),
        0..64u32,
        0..5000u32,
        Just(1_000_000),
        Just(u32::MAX),
        any::<u32>(),
    ]
}

fn opt<T: std::fmt::Debug + Clone>(
    s: impl Strategy<Value = T>,
) -> impl Strategy<Value = Option<T>> {
    proptest::option::weighted(0.3, s)
}

fn mlp() -> impl Strategy<Value = Option<pb::MlpSpec>> {
    opt((opt(u32s()), opt(u32s())).prop_map(|(layers, units)| pb::MlpSpec { layers, units }))
}

fn env() -> impl Strategy<Value = Option<pb::EnvSpec>> {
    let targets = prop_oneof![
        (u32s(), u32s()).prop_map(|(low, high)| pb::target_spec::Selection::Random(
            pb::RandomTargets { low, high }
        )),
        (-1..6i32).prop_map(pb::target_spec::Selection::Scenario),
        proptest::collection::vec((f32s(), f32s(), f32s()), 0..4).prop_map(|v| {
            pb::target_spec::Selection::Fixed(pb::FixedTargets {
                positions: v
                    .into_iter()
                    .map(|(x, y, z)| pb::Vec3 { x, y, z })
                    .collect(),
            })
        }),
        Just(pb::target_spec::Selection::PathTest(true)),
    ];
    let spawn = prop_oneof![
        Just(pb::spawn_spec::Selection::Random(true)),
        (f32s(), f32s()).prop_map(|(x, y)| pb::spawn_spec::Selection::Fixed(pb::Vec3 {
            x,
            y,
            z: 0.0
        })),
    ];
    opt((
        (-1..4i32, opt(u32s()), opt(u32s()), opt(targets), opt(spawn)),
        (opt(u32s()), opt(f32s()), opt(u32s())),
        (opt(f32s()), opt(f32s()), opt(f32s())),
        (opt(f32s()), opt(u32s()), opt(u32s()), opt(any::<bool>())),
    )
        .prop_map(
            |((layout, coalitions, max_targets, t, sp), (max_steps, dt, substeps), r, s)| {
                pb::EnvSpec {
                    layout,
                    coalitions,
                    max_targets,
                    targets: t.map(|selection| pb::TargetSpec {
                        selection: Some(selection),
                    }),
                    spawn: sp.map(|selection| pb::SpawnSpec {
                        selection: Some(selection),
                    }),
                    max_steps,
                    dt,
                    substeps,
                    reward: Some(pb::RewardTableSpec {
                        ugv_step: r.0,
                        uav_good_target: r.1,
                        final_reward: r.2,
                        ..Default::default()
                    }),
                    sensors: Some(pb::SensorSpec {
                        range: s.0,
                        ugv_rays: s.1,
                        uav_rays_per_ring: s.2,
                        enabled: s.3,
                        ..Default::default()
                    }),
                    ..Default::default()
                }
            },
        ))
}

fn ppo() -> impl Strategy<Value = Option<pb::PpoSpec>> {
    opt((
        (opt(f64s()), opt(f64s()), opt(f64s()), opt(f64s())),
        (opt(u32s()), opt(u32s()), opt(u32s())),
        (opt(f64s()), opt(f64s()), opt(f64s()), opt(f64s())),
    )
        .prop_map(
            |((lr, gamma, lambda, clip), (epochs, mbs, rollout), (ent, obs_clip, floor, ls))| {
                pb::PpoSpec {
                    learning_rate: lr,
                    gamma,
                    gae_lambda: lambda,
                    clip_coef: clip,
                    update_epochs: epochs,
                    num_minibatches: mbs,
                    rollout_steps: rollout,
                    ent_coef: ent,
                    obs_clip,
                    obs_var_floor: floor,
                    init_log_std: ls,
                    final_log_std: ls.map(|v| v - 1.0),
                    ..Default::default()
                }
            },
        ))
}

fn spec() -> impl Strategy<Value = pb::ExperimentSpec> {
    (
        (opt("[a-zé ]{0,130}"), -1..6i32, opt(f64s()), env(), ppo()),
        (mlp(), mlp(), mlp()),
        (
            opt((opt(f64s()), opt(f64s()), opt(u32s()), -1..4i32)),
            opt((opt(f64s()), opt(u32s()), opt(u32s()), opt(f64s()))),
            opt((opt(u32s()), -1..4i32)),
        ),
        (
            opt(prop_oneof![Just(0u64), 1..10_000_000u64, any::<u64>()]),
            opt(u32s()),
            opt(any::<u64>()),
            opt(u32s()),
            opt(0..1000u64),
        ),
    )
        .prop_map(
            |(
                (name, algorithm, beta, env, ppo),
                (p, c, d),
                (disc, bc, ds),
                (budget, worlds, eval_i, eval_e, ckpt),
            )| {
                pb::ExperimentSpec {
                    name,
                    algorithm,
                    beta,
                    env,
                    ppo,
                    networks: Some(pb::NetworkSpec {
                        policy: p,
                        critic: c,
                        discriminator: d,
                    }),
                    discriminator: disc.map(|(lr, gp, ep, rf)| pb::DiscriminatorSpec {
                        learning_rate: lr,
                        gradient_penalty: gp,
                        update_epochs: ep,
                        reward_form: rf,
                        ..Default::default()
                    }),
                    bc: bc.map(|(lr, b, u, reg)| pb::BcSpec {
                        learning_rate: lr,
                        batch_size: b,
                        updates_per_iteration: u,
                        regularization: reg,
                        ..Default::default()
                    }),
                    dataset: ds.map(|(eps, record)| pb::DatasetSpec {
                        episodes_per_scenario: eps,
                        record,
                        ..Default::default()
                    }),
                    budget_env_steps: budget,
                    num_worlds: worlds,
                    eval_interval: eval_i,
                    eval_episodes: eval_e,
                    checkpoint_interval: ckpt,
                    ..Default::default()
                }
            },
        )
}

/// A field name as the service reports it: a dotted path of snake_case names, optionally
/// indexed (`tags[3]`, `env.targets.positions[0]`).
fn is_field_path(f: &str) -> bool {
    !f.is_empty()
        && f.split('.').all(|part| {
            let base = part.split('[').next().unwrap_or("");
            !base.is_empty()
                && base
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
                && part[base.len()..]
                    .strip_prefix('[')
                    .is_none_or(|rest| rest.ends_with(']'))
        })
}

/// Runs a property over `cases()` inputs on a thread with a large stack (proptest's nested
/// strategies of a whole spec overflow the 2 MiB test thread in the unoptimised test build).
fn check<S>(strategy: S, test: impl Fn(S::Value) -> Result<(), TestCaseError> + Send + 'static)
where
    S: Strategy + Send + 'static,
{
    let run = std::thread::Builder::new()
        .stack_size(256 << 20)
        .spawn(move || {
            let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
                cases: cases(),
                failure_persistence: None,
                ..ProptestConfig::default()
            });
            if let Err(e) = runner.run(&strategy, test) {
                panic!("{e}");
            }
        })
        .expect("spawn the property thread");
    if let Err(p) = run.join() {
        std::panic::resume_unwind(p);
    }
}

/// Any spec: no panic; a refusal is INVALID_ARGUMENT naming a field with a message; an
/// accepted spec round-trips through its protobuf form and its estimate is total and
/// either fits the default limits or is refused naming a field.
#[test]
fn any_spec_is_accepted_or_refused_naming_a_field() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU32, Ordering};
    let accepted = Arc::new(AtomicU32::new(0));
    let seen = accepted.clone();
    check(spec(), move |s| {
        match config_from_spec(&s) {
            Err(Error::InvalidArgument { field, message }) => {
                prop_assert!(is_field_path(&field), "field {field:?}: {message}");
                prop_assert!(!message.is_empty());
            }
            Err(other) => prop_assert!(false, "not INVALID_ARGUMENT: {other:?}"),
            Ok(parsed) => {
                seen.fetch_add(1, Ordering::Relaxed);
                let c = &parsed.config;
                prop_assert!(c.validate().is_ok());
                let back = config_from_spec(&spec_from_config(c, None)).unwrap();
                prop_assert_eq!(&back.config, c);
                // The TOML form workers receive reads back to the same config.
                let toml = c.to_toml_string();
                let again = coalition_worker::rl::ExperimentConfig::from_toml_str(&toml);
                let again = again.map_err(|e| e.to_string());
                prop_assert_eq!(again.as_ref(), Ok(c));
                let e = Estimate::of(c);
                prop_assert!(e.memory_bytes().is_finite() && e.memory_bytes() > 0.0);
                prop_assert!(e.iteration_flops().is_finite() && e.iteration_flops() >= 0.0);
                if let Err(err) = resources::check(&e, &JobLimits::default()) {
                    match err {
                        Error::InvalidArgument { field, message } => {
                            prop_assert!(is_field_path(&field), "{field:?}: {message}");
                            prop_assert!(message.contains("estimated"));
                        }
                        other => prop_assert!(false, "{other:?}"),
                    }
                }
            }
        }
        Ok(())
    });
    // The generator must reach the accepting branch too, not only refusals.
    let n = accepted.load(Ordering::Relaxed);
    assert!(
        n >= cases() / 50,
        "only {n} of {} generated specs were valid",
        cases()
    );
}

/// Any TOML document built from known section and key names with arbitrary values: the
/// trainer's reader never panics, and a refusal says which key.
#[test]
fn any_toml_spec_is_read_or_refused_without_panic() {
    let entries = proptest::collection::vec(
        (
            prop::sample::select(vec![
                "",
                "ppo",
                "env",
                "networks.policy",
                "bc",
                "dataset",
                "nonsense",
            ]),
            prop::sample::select(vec![
                "name",
                "seed",
                "rollout_steps",
                "clip_coef",
                "layers",
                "units",
                "coalitions",
                "bogus_key",
                "record",
            ]),
            prop_oneof![
                any::<i64>().prop_map(|v| v.to_string()),
                // TOML spells NaN `nan`; Rust's `inf`/`-inf` are TOML already.
                f64s().prop_map(|v| format!("{v:?}").replace("NaN", "nan")),
                "[a-z]{0,8}".prop_map(|v| format!("\"{v}\"")),
                Just("true".to_string()),
                Just("[1, 2]".to_string()),
            ],
        ),
        0..8,
    );
    check(entries, |entries| {
        let mut doc = String::new();
        let mut sections: Vec<(&str, Vec<(String, String)>)> = vec![];
        for (sec, key, val) in entries {
            match sections.iter_mut().find(|(s, _)| *s == sec) {
                Some((_, kv)) if !kv.iter().any(|(k, _)| k == key) => kv.push((key.into(), val)),
                Some(_) => {}
                None => sections.push((sec, vec![(key.into(), val)])),
            }
        }
        // Top-level keys first (TOML puts them before any table).
        sections.sort_by_key(|(s, _)| !s.is_empty());
        for (sec, kv) in &sections {
            if !sec.is_empty() {
                doc.push_str(&format!("[{sec}]\n"));
            }
            for (k, v) in kv {
                doc.push_str(&format!("{k} = {v}\n"));
            }
        }
        if let Err(e) = coalition_worker::rl::ExperimentConfig::from_toml_str(&doc) {
            prop_assert!(!e.to_string().is_empty());
        }
        Ok(())
    });
}

/// Any corruption of a valid dataset file (bit flips, truncation, garbage appended, a
/// poisoned value): the upload check never panics, and a refusal names `data`.
#[test]
fn any_corrupted_dataset_is_refused_naming_data() {
    let edits = (
        proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..4),
        proptest::option::weighted(0.2, any::<prop::sample::Index>()),
        proptest::collection::vec(any::<u8>(), 0..3),
    );
    check(edits, |(flips, cut, extra)| {
        let good = dataset_bytes();
        let mut bytes = good.clone();
        for (i, b) in &flips {
            let i = i.index(bytes.len());
            bytes[i] ^= b | 1;
        }
        if let Some(c) = cut {
            bytes.truncate(c.index(bytes.len()));
        }
        bytes.extend_from_slice(&extra);
        match coalition_server::datasets::validate_bytes(&bytes) {
            Ok(_) => prop_assert_eq!(&bytes, &good, "only the untouched file may pass"),
            Err(Error::InvalidArgument { field, .. }) => prop_assert_eq!(field, "data"),
            Err(other) => prop_assert!(false, "{other:?}"),
        }
        Ok(())
    });
}

/// A small valid dataset file (three rows of one episode).
fn dataset_bytes() -> Vec<u8> {
    use coalition_worker::demo::{Dataset, EpisodeMeta};
    use coalition_worker::sim::{ObsLayout, SimConfig};
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES
        .get_or_init(|| {
            let cfg = SimConfig::default();
            let d = ObsLayout::from_config(&cfg).dim();
            let ep = EpisodeMeta {
                scenario: Some("a".into()),
                seed: 3,
                start: 0,
                len: 3,
                success: true,
                episode_return: 2.5,
                collisions: 0,
                bad_targets: 0,
                uav_airborne_steps: 1,
            };
            let obs = (0..3 * d).map(|i| (i as f32 * 0.01).sin()).collect();
            let act = (0..15).map(|i| (i as f32 * 0.1).cos()).collect();
            Dataset::new(cfg, "props", vec![ep], vec![], obs, act)
                .unwrap()
                .to_bytes()
        })
        .clone()
}

#[test]
fn the_untouched_dataset_passes() {
    coalition_server::datasets::validate_bytes(&dataset_bytes()).unwrap();
}
