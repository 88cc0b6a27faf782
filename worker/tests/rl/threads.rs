//! `--threads`: a run's results depend on its shards (groups of worlds per rollout, gradient
//! shards per minibatch), never on how many threads run them.

use coalition_worker::rl::{Algorithm, Trainer, VecSink, keys};
use coalition_worker::sim::TargetSelection;
use coalition_worker::threads::Threads;

use crate::checkpoint::comparable;
use crate::learning_sim::{expert, small};

/// IADRL with a BC warm start and DAgger labels (the demonstrators run world by world too),
/// 3 worlds × 2 coalitions on random targets, an evaluation inside; its metrics and exported
/// policy file.
fn run(threads: usize, shards: usize) -> (Vec<(u64, String, u64)>, Vec<u8>) {
    let mut cfg = small(Algorithm::Iadrl, TargetSelection::default(), 150);
    cfg.num_worlds = 3;
    cfg.env.coalitions = 2;
    cfg.ppo.rollout_steps = 96;
    cfg.bc.regularization = 1.0;
    cfg.bc.dagger_rows = 2_000;
    cfg.bc.pretrain_updates = 20;
    cfg.eval_interval = 2;
    cfg.eval_episodes = 2;
    cfg.budget_env_steps = 96 * 6 * 4;
    let mut t = Trainer::for_sim(cfg, Some(expert().clone())).unwrap();
    t.set_threads(Threads::new(threads).unwrap());
    t.set_shards(shards);
    let mut sink = VecSink::default();
    while !t.is_done() {
        t.run_iteration(&mut sink).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("policy.safetensors");
    t.export_policy(&path).unwrap();
    (comparable(&sink), std::fs::read(&path).unwrap())
}

#[test]
fn one_shard_gives_one_threads_run_on_three_threads() {
    let one = run(1, 1);
    assert!(one.0.iter().any(|r| r.1 == keys::COMPLETION_RATE));
    assert_eq!(run(3, 1), one, "3 threads, 1 shard");
}

#[test]
fn shards_not_threads_decide_the_result() {
    let two_shards = run(1, 2);
    assert_eq!(run(2, 2), two_shards, "2 shards on 1 and on 2 threads");
    assert_eq!(
        run(3, 3),
        run(1, 3),
        "3 shards (a group per world) on 3 and on 1 thread"
    );
    // Two shards draw their noise from two streams and sum the gradient in another order: a
    // different run, or the shards were never cut.
    assert_ne!(two_shards, run(1, 1));
}

/// One PPO step from the same networks on the same rows, whole and as 3 shards on 2 threads,
/// each with the policy's and the critic's passes together or as pieces of their own (on one
/// thread and on two): the same update up to float summation order.
#[test]
fn a_sharded_ppo_step_is_the_whole_minibatchs_step() {
    use candle_core::{Device, Tensor};
    use coalition_worker::rl::nn::Mlp;
    use coalition_worker::rl::optim::AdamW;
    use coalition_worker::rl::policy::Policy;
    use coalition_worker::rl::ppo::{self, Minibatch};
    use coalition_worker::rl::rng::Rng;
    use coalition_worker::threads::split_ranges;

    let (obs, act, rows) = (7, 3, 96);
    let mut data = Rng::new(11);
    let mut r = |n: usize| -> Vec<f32> { (0..n).map(|_| data.normal()).collect() };
    let (xo, xa, lp, ad, rt, vo, eo, ea) = (
        r(rows * obs),
        r(rows * act),
        r(rows),
        r(rows),
        r(rows),
        r(rows),
        r(rows * obs),
        r(rows * act),
    );
    let dev = &Device::Cpu;
    let batch = |range: std::ops::Range<usize>| -> Minibatch {
        let n = range.len();
        let part = |v: &[f32], w: usize| v[range.start * w..range.end * w].to_vec();
        Minibatch {
            obs: Tensor::from_vec(part(&xo, obs), (n, obs), dev).unwrap(),
            actions: Tensor::from_vec(part(&xa, act), (n, act), dev).unwrap(),
            old_logp: Tensor::from_vec(part(&lp, 1), n, dev).unwrap(),
            adv: Tensor::from_vec(part(&ad, 1), n, dev).unwrap(),
            returns: Tensor::from_vec(part(&rt, 1), n, dev).unwrap(),
            old_values: Tensor::from_vec(part(&vo, 1), n, dev).unwrap(),
            expert: Some((
                Tensor::from_vec(part(&eo, obs), (n, obs), dev).unwrap(),
                Tensor::from_vec(part(&ea, act), (n, act), dev).unwrap(),
                0.5,
            )),
        }
    };
    let step = |shards: Vec<Minibatch>, threads: usize, split_nets: bool| {
        let mut init = Rng::new(5);
        let policy = Policy::new(obs, &[16, 16], act, -0.5, &mut init).unwrap();
        let critic = Mlp::new(obs, &[16, 16], 1, 1.0, &mut init).unwrap();
        let mut vars = policy.vars();
        vars.extend(critic.vars());
        // ε = 1 makes Adam's first step ≈ g / (|g| + 1), linear in the gradient (with a small
        // ε it is ±lr for every gradient, and a near-zero one could flip sign on rounding).
        let mut opt = AdamW::for_vars(&vars, 1.0, 1.0, 0.0);
        let p = coalition_worker::rl::PpoConfig::default();
        let t = Threads::new(threads).unwrap();
        let st =
            ppo::update_sharded(&policy, &critic, &mut opt, (&shards, split_nets), &p, &t).unwrap();
        let params: Vec<f32> = vars
            .iter()
            .flat_map(|v| {
                v.as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
            })
            .collect();
        (params, st)
    };
    let three = || {
        split_ranges(rows, 3)
            .into_iter()
            .map(batch)
            .collect::<Vec<_>>()
    };
    let (whole, s1) = step(vec![batch(0..rows)], 1, false);
    for (threads, split_nets) in [(2, false), (2, true), (1, true)] {
        let (sharded, s3) = step(three(), threads, split_nets);
        let worst = whole
            .iter()
            .zip(&sharded)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(
            worst < 1e-5,
            "split {split_nets}: parameters differ by {worst}"
        );
        for (a, b) in [
            (s1.policy_loss, s3.policy_loss),
            (s1.value_loss, s3.value_loss),
            (s1.approx_kl, s3.approx_kl),
            (s1.clip_frac, s3.clip_frac),
            (s1.grad_norm, s3.grad_norm),
            (s1.entropy, s3.entropy),
        ] {
            assert!(
                (a - b).abs() <= 1e-5 * a.abs().max(1.0),
                "split {split_nets}: {a} vs {b}"
            );
        }
    }
}
