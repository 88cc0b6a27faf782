//! Learning tests on the real simulator (small networks, one coalition, fixed seeds), with
//! τ_E recorded once per test binary by the scripted demonstrator.

use std::sync::OnceLock;

use coalition_worker::rl::{
    Algorithm, DiscriminatorConfig, ExperimentConfig, ExpertData, NullSink, Trainer, VecSink, keys,
};
use coalition_worker::sim::TargetSelection;
use coalition_worker::threads::Threads;

/// 5 completed demonstrations per Fig. 4 scenario (20 in all), default simulator.
pub fn expert() -> &'static ExpertData {
    static E: OnceLock<ExpertData> = OnceLock::new();
    E.get_or_init(|| {
        let mut cfg = ExperimentConfig::default();
        cfg.dataset.episodes_per_scenario = 5;
        let ds = coalition_worker::rl::data::record_for(&cfg, &Threads::single())
            .expect("recording τ_E");
        coalition_worker::rl::data::from_dataset(&ds, &cfg.env).unwrap()
    })
}

/// Small networks (2 × 64), one coalition per world.
pub fn small(alg: Algorithm, targets: TargetSelection, max_steps: usize) -> ExperimentConfig {
    let mut c = ExperimentConfig {
        algorithm: alg,
        seed: 3,
        num_worlds: 8,
        ..Default::default()
    };
    c.env.targets = targets;
    c.env.max_steps = max_steps;
    for m in [
        &mut c.networks.policy,
        &mut c.networks.critic,
        &mut c.networks.discriminator,
    ] {
        m.layers = 2;
        m.units = 64;
    }
    c.ppo.rollout_steps = 128;
    c.ppo.num_minibatches = 4;
    c.ppo.update_epochs = 4;
    c.ppo.learning_rate = 1e-3;
    c.discriminator.num_minibatches = 4;
    c.eval_interval = 0;
    c.eval_episodes = 8;
    c.checkpoint_interval = 0;
    c
}

#[test]
fn bc_fits_the_demonstrations() {
    let mut c = small(Algorithm::Bc, TargetSelection::default(), 200);
    c.num_worlds = 1;
    c.ppo.rollout_steps = 32;
    c.bc.updates_per_iteration = 100;
    c.bc.learning_rate = 3e-3;
    c.budget_env_steps = 32 * 15;
    let mut t = Trainer::for_sim(c, Some(expert().clone())).unwrap();
    let before = t.expert_action_mse().unwrap();
    while !t.is_done() {
        t.run_iteration(&mut NullSink).unwrap();
    }
    let after = t.expert_action_mse().unwrap();
    eprintln!("sim BC: action MSE on τ_E {before:.4} → {after:.4}");
    // Stated bound: below 0.05 per action component (the untrained policy: ≈ 0.2–0.4).
    assert!(after < 0.05 && after < before / 3.0, "{before} → {after}");
}

#[test]
fn discriminator_separates_demonstrations_from_random_actions() {
    use candle_core::{Device, Tensor};
    use coalition_worker::rl::gail::{self, Discriminator};
    use coalition_worker::rl::nn::Mlp;
    use coalition_worker::rl::normalizer::ObsNormalizer;
    use coalition_worker::rl::optim::AdamW;
    use coalition_worker::rl::rng::Rng;
    let e = expert();
    let (d, a) = (e.obs_dim, e.act_dim);
    let mut norm = ObsNormalizer::new(d, 10.0);
    norm.stats.update(&e.obs);
    let mut obs = e.obs.clone();
    norm.normalize(&mut obs);
    let mut rng = Rng::new(4);
    let net = Mlp::new(d + a, &[128, 128], 1, 1.0, &mut rng).unwrap();
    // lr 1e-3 rather than the spec default 3e-4 so that the test fits CI: with 3e-4 it
    // takes ≈ 1000 steps to reach mean D 0.31 / 0.67.
    let opt = AdamW::for_vars(&net.vars(), 1e-3, 1e-8, 0.0);
    let mut disc = Discriminator { net, opt };
    let gp = DiscriminatorConfig::default().gradient_penalty;
    let b = 256;
    let batch = |rng: &mut Rng, random: bool| -> Tensor {
        let mut x = Vec::with_capacity(b * (d + a));
        for _ in 0..b {
            let i = rng.below(e.len());
            x.extend_from_slice(&obs[i * d..(i + 1) * d]);
            if random {
                x.extend((0..a).map(|_| rng.next_f64() as f32 * 2.0 - 1.0));
            } else {
                x.extend_from_slice(&e.actions[i * a..(i + 1) * a]);
            }
        }
        Tensor::from_vec(x, (b, d + a), &Device::Cpu).unwrap()
    };
    for _ in 0..500 {
        let (xp, xe) = (batch(&mut rng, true), batch(&mut rng, false));
        let alpha: Vec<f32> = (0..b).map(|_| rng.next_f64() as f32).collect();
        disc.train_step(&xp, &xe, &alpha, gp).unwrap();
    }
    let mean_d = |x: &Tensor| {
        let z = disc.logits(x).unwrap();
        z.iter().map(|&z| gail::prob(z)).sum::<f64>() / z.len() as f64
    };
    let (ed, rd) = (
        mean_d(&batch(&mut rng, false)),
        mean_d(&batch(&mut rng, true)),
    );
    eprintln!("sim D (2 × 128): mean D on τ_E {ed:.3}, on random actions {rd:.3}");
    assert!(ed < 0.3 && rd > 0.7, "expert {ed}, random {rd}");
}

#[test]
fn ppo_improves_return_on_one_low_target() {
    let mut c = small(
        Algorithm::Ppo,
        TargetSelection::Random { low: 1, high: 0 },
        300,
    );
    c.budget_env_steps = 128 * 8 * 30;
    let mut t = Trainer::for_sim(c, None).unwrap();
    let mut sink = VecSink::default();
    while !t.is_done() {
        t.run_iteration(&mut sink).unwrap();
    }
    let r = sink.series(keys::EPISODIC_RETURN);
    let first: f64 = r[..3].iter().map(|x| x.1).sum::<f64>() / 3.0;
    let last: f64 = r[r.len() - 3..].iter().map(|x| x.1).sum::<f64>() / 3.0;
    eprintln!("sim PPO one low target: training return {first:.1} → {last:.1}");
    assert!(last > first + 20.0, "{first} → {last}");
}

/// IADRL on the Fig. 12 two-target task — one high target at (−5, −5, 5) above one low target
/// at (−5, −5, 1) — from a fixed start in the aisle, one coalition per world, τ_E = 20
/// demonstrator episodes of the same task: exactly `specs/quick.toml` but for the seed, so the
/// spec users start from is the one shown to learn.
///
/// **Seeds.** 21, 22 and 23 were fixed before any of them was run; the spec was tuned on seeds
/// 1–16 (per-seed figures in BENCHMARKS.md). Each seed's figures are printed and each must
/// reach deterministic completion ≥ 0.8 (the untrained policy: 0) and training completion
/// ≥ 0.8 over its last 5 iterations.
///
/// PPO alone does not get there on this task (same spec, `algorithm = "ppo"`, no warm start:
/// the UGV learns its target, the UAV learns to stay docked, completion 0): the UAV's airborne
/// step cost makes taking off look bad until the demonstrations say when to take off.
/// A trainer of `base` on `seed`, over the τ_E loaded once for every seed.
fn on_seed(base: &ExperimentConfig, expert: &Option<ExpertData>, seed: u64) -> Trainer {
    let c = ExperimentConfig {
        seed,
        ..base.clone()
    };
    Trainer::for_sim(c, expert.clone()).unwrap()
}

#[test]
fn iadrl_completes_the_two_target_task_on_unchosen_seeds() {
    let base = ExperimentConfig::from_toml_str(include_str!("../../../specs/quick.toml")).unwrap();
    let expert = coalition_worker::rl::data::load_expert(&base, &Threads::single()).unwrap();
    let train = |seed: u64| {
        let mut t = on_seed(&base, &expert, seed);
        let untrained = t.evaluate(10, 99, false).unwrap().summary;
        let mut sink = VecSink::default();
        while !t.is_done() {
            t.run_iteration(&mut sink).unwrap();
        }
        let trained = t.evaluate(10, 99, false).unwrap().summary;
        let c = sink.series(keys::COMPLETION_RATE);
        let last = c[c.len() - 5..].iter().map(|x| x.1).sum::<f64>() / 5.0;
        eprintln!(
            "sim IADRL Fig. 12 task, seed {seed}: training completion (last 5 iterations) \
             {last:.2}; deterministic policy: completion {:.2} → {:.2}, return {:.1} → {:.1}, \
             steps {:.0} → {:.0}",
            untrained.completion_rate,
            trained.completion_rate,
            untrained.mean_return,
            trained.mean_return,
            untrained.mean_steps,
            trained.mean_steps,
        );
        assert_eq!(untrained.completion_rate, 0.0, "seed {seed}: {untrained:?}");
        (seed, last, trained.completion_rate)
    };
    // One thread per seed: each run is a function of its seed alone, and the machine's cores
    // would otherwise idle while this test runs on its own.
    let results: Vec<(u64, f64, f64)> = std::thread::scope(|s| {
        let runs: Vec<_> = [21, 22, 23].map(|seed| s.spawn(move || train(seed))).into();
        runs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for &(seed, last, det) in &results {
        assert!(
            last >= 0.8 && det >= 0.8,
            "seed {seed}: training {last}, deterministic {det}; all: {results:?}"
        );
    }
}

/// Random targets (one low, one high, anywhere on the rack faces; random spawn) with BC, DAgger
/// and the route-hint sensor: exactly `specs/random-hint.toml` but for the seed.
///
/// **Seeds.** 31, 32 and 33 were fixed before any of them was run; the spec was run on seeds
/// 1–3 (deterministic completion 0.66 / 0.82 / 0.78 over 50 episodes, BENCHMARKS.md). Each must
/// reach deterministic completion ≥ 0.5 over 20 episodes (the untrained policy: 0).
#[test]
fn bc_with_dagger_and_the_route_hint_reaches_random_targets_on_unchosen_seeds() {
    let base =
        ExperimentConfig::from_toml_str(include_str!("../../../specs/random-hint.toml")).unwrap();
    let expert = coalition_worker::rl::data::load_expert(&base, &Threads::single()).unwrap();
    let train = |seed: u64| {
        let mut t = on_seed(&base, &expert, seed);
        let untrained = t.evaluate(20, 99, false).unwrap().summary;
        while !t.is_done() {
            t.run_iteration(&mut NullSink).unwrap();
        }
        let trained = t.evaluate(20, 99, false).unwrap().summary;
        eprintln!(
            "sim BC + DAgger + route hint, random targets, seed {seed}: deterministic \
             completion {:.2} → {:.2}, targets reached {:.2} → {:.2}, steps {:.0} → {:.0}",
            untrained.completion_rate,
            trained.completion_rate,
            untrained.targets_reached_fraction,
            trained.targets_reached_fraction,
            untrained.mean_steps,
            trained.mean_steps,
        );
        assert_eq!(untrained.completion_rate, 0.0, "seed {seed}: {untrained:?}");
        (seed, trained.completion_rate)
    };
    let results: Vec<(u64, f64)> = std::thread::scope(|s| {
        let runs: Vec<_> = [31, 32, 33].map(|seed| s.spawn(move || train(seed))).into();
        runs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for &(seed, det) in &results {
        assert!(
            det >= 0.5,
            "seed {seed}: deterministic {det}; all: {results:?}"
        );
    }
}
