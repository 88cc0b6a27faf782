//! Learning on the toy reach task: fast checks that each algorithm learns at all.

use coalition_worker::rl::{Algorithm, NullSink, VecSink, keys};

use crate::toy::{toy_config, toy_trainer};

#[test]
fn ppo_learns_to_reach_on_the_toy_task() {
    let mut cfg = toy_config(Algorithm::Ppo, 4);
    cfg.budget_env_steps = 64 * 4 * 60;
    let mut t = toy_trainer(cfg);
    let before = t.evaluate(16, 3, false).unwrap().summary;
    let mut late = Vec::new();
    while !t.is_done() {
        let s = t.run_iteration(&mut NullSink).unwrap();
        if s.iteration > 50 {
            late.push(s.episodes.completion_rate);
        }
    }
    let after = t.evaluate(16, 3, false).unwrap().summary;
    let late_completion = late.iter().sum::<f64>() / late.len() as f64;
    eprintln!(
        "toy PPO: eval return {:.2} → {:.2}; training completion over the last 10 iterations {:.2}",
        before.mean_return, after.mean_return, late_completion
    );
    // The untrained policy reaches almost nothing (return ≈ −0.6); reaching is worth ≥ +5.
    assert!(after.mean_return > before.mean_return + 3.0);
    assert!(late_completion >= 0.8, "{late_completion}");
}

#[test]
fn bc_fits_the_toy_expert() {
    let mut cfg = toy_config(Algorithm::Bc, 2);
    cfg.budget_env_steps = 64 * 2 * 8;
    let mut t = toy_trainer(cfg);
    let before = t.expert_action_mse().unwrap();
    while !t.is_done() {
        t.run_iteration(&mut NullSink).unwrap();
    }
    let after = t.expert_action_mse().unwrap();
    eprintln!("toy BC: action MSE {before:.4} → {after:.4}");
    assert!(after < 0.05, "{after}");
    let eval = t.evaluate(16, 3, false).unwrap().summary;
    assert!(eval.completion_rate >= 0.8, "{}", eval.completion_rate);
}

#[test]
fn dagger_labels_the_learners_own_states_and_closes_the_gap() {
    // BC with DAgger: the rollout states are labelled by the toy's expert and kept; the
    // policy's gap to those labels on its own states falls, and it reaches the target.
    let mut cfg = toy_config(Algorithm::Bc, 2);
    cfg.budget_env_steps = 64 * 2 * 8;
    cfg.bc.dagger_rows = 4096;
    let mut t = toy_trainer(cfg);
    let mut sink = VecSink::default();
    while !t.is_done() {
        t.run_iteration(&mut sink).unwrap();
    }
    let gap: Vec<f64> = sink
        .records
        .iter()
        .filter(|r| r.1 == keys::DAGGER_LABEL_MSE)
        .map(|r| r.2)
        .collect();
    eprintln!("toy DAgger: label MSE per iteration {gap:.4?}");
    assert_eq!(gap.len(), 8);
    assert!(gap[7] < 0.5 * gap[0] && gap[7] < 0.05, "{gap:?}");
    let eval = t.evaluate(16, 3, false).unwrap().summary;
    assert!(eval.completion_rate >= 0.8, "{}", eval.completion_rate);
}

#[test]
fn discriminator_separates_expert_from_random_actions_on_the_toy_task() {
    // D alone (the paper's sizes scaled down to 2 × 32), expert (o, a_E) against the same
    // observations with uniformly random actions, the default gradient penalty.
    use candle_core::{Device, Tensor};
    use coalition_worker::rl::gail::Discriminator;
    use coalition_worker::rl::nn::Mlp;
    use coalition_worker::rl::optim::AdamW;
    use coalition_worker::rl::rng::Rng;
    let expert = crate::toy::record_expert(40, 11);
    let mut rng = Rng::new(1);
    let net = Mlp::new(6, &[32, 32], 1, 1.0, &mut rng).unwrap();
    let opt = AdamW::for_vars(&net.vars(), 1e-3, 1e-8, 0.0);
    let mut d = Discriminator { net, opt };
    let gp = coalition_worker::rl::DiscriminatorConfig::default().gradient_penalty;
    let b = 128;
    let batch = |rng: &mut Rng, random: bool| -> Tensor {
        let mut x = Vec::with_capacity(b * 6);
        for _ in 0..b {
            let i = rng.below(expert.len());
            x.extend_from_slice(&expert.obs[i * 4..(i + 1) * 4]);
            if random {
                x.extend([
                    rng.next_f64() as f32 * 2.0 - 1.0,
                    rng.next_f64() as f32 * 2.0 - 1.0,
                ]);
            } else {
                x.extend_from_slice(&expert.actions[i * 2..(i + 1) * 2]);
            }
        }
        Tensor::from_vec(x, (b, 6), &Device::Cpu).unwrap()
    };
    let mut last = None;
    for _ in 0..400 {
        let (xp, xe) = (batch(&mut rng, true), batch(&mut rng, false));
        let alpha: Vec<f32> = (0..b).map(|_| rng.next_f64() as f32).collect();
        last = Some(d.train_step(&xp, &xe, &alpha, gp).unwrap());
    }
    let s = last.unwrap();
    // Held-out batches.
    let mean_d = |x: &Tensor| {
        let z = d.logits(x).unwrap();
        z.iter()
            .map(|&z| coalition_worker::rl::gail::prob(z))
            .sum::<f64>()
            / z.len() as f64
    };
    let (e, r) = (
        mean_d(&batch(&mut rng, false)),
        mean_d(&batch(&mut rng, true)),
    );
    eprintln!(
        "toy D: expert {e:.3}, random {r:.3}, last loss {:.3}",
        s.loss
    );
    // D says 0 on expert data and 1 on policy (here: random) data; chance is 0.5 / 0.5.
    assert!(e < 0.35 && r > 0.65, "expert {e}, random {r}");
}
