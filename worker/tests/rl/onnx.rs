//! `coalition export --onnx` checked by an independent runtime: tract runs the model written
//! by `rl::onnx` on observations the simulator recorded, and its actions match candle's
//! deterministic policy (the trainer's own code) within 1e-5.

use coalition_worker::rl::normalizer::ObsNormalizer;
use coalition_worker::rl::onnx::policy_to_onnx;
use coalition_worker::rl::policy::{self, Policy};
use coalition_worker::sim::{Rng, SimConfig, VecSim};
use tract_onnx::prelude::*;

/// `steps` steps of 4 five-coalition worlds under random actions: the rows a robot would feed
/// the policy, with rays that see racks, walls and other agents, and UAVs both docked and flying.
fn recorded_observations(cfg: &SimConfig, steps: usize) -> (Vec<f32>, usize) {
    let mut sim = VecSim::new(cfg.clone(), 4).unwrap();
    let (n, d) = (sim.num_agents(), sim.obs_dim());
    let mut obs = vec![0.0; n * d];
    let (mut rew, mut term, mut trunc) = (vec![0.0; n], vec![false; n], vec![false; n]);
    sim.reset(3, &mut obs);
    let mut rng = Rng::new(4);
    let mut rows = obs.clone();
    for _ in 0..steps {
        let act: Vec<f32> = (0..n * sim.act_dim())
            .map(|_| rng.uniform(-1.0, 1.0))
            .collect();
        sim.step(&act, &mut obs, &mut rew, &mut term, &mut trunc);
        rows.extend_from_slice(&obs);
    }
    (rows, d)
}

/// A policy whose actions span the bounds (the initial output gain 0.01 scaled up 300×, so
/// that the final `Clip` is exercised) and whose normaliser has seen the recorded rows (so
/// constant features have tiny variances and the observation `Clip` is exercised too).
fn policy_file(obs: &[f32], d: usize, cfg: &SimConfig) -> policy::PolicyFile {
    let policy = Policy::new(d, &[64, 64], 5, -0.5, &mut Rng::new(7)).unwrap();
    let last = policy.net.layers().last().unwrap();
    last.w.set(&(last.w.as_tensor() * 300.0).unwrap()).unwrap();
    let mut norm = ObsNormalizer::new(d, 10.0);
    norm.stats.update(&obs[..obs.len() / 2]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("policy.safetensors");
    policy::export(&path, &policy, &norm, cfg, &[("algorithm", "iadrl".into())]).unwrap();
    // Read back, as `coalition export --onnx` does: the file is the contract.
    policy::load(&path).unwrap()
}

fn tract_actions(model: &[u8], obs: &[f32], d: usize) -> Vec<f32> {
    let n = obs.len() / d;
    let plan = tract_onnx::onnx()
        .model_for_read(&mut &model[..])
        .unwrap()
        .with_input_fact(0, f32::fact([n, d]).into())
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let input = tract_ndarray::Array2::from_shape_vec((n, d), obs.to_vec()).unwrap();
    let out = plan.run(tvec!(Tensor::from(input).into())).unwrap();
    out[0]
        .to_plain_array_view::<f32>()
        .unwrap()
        .iter()
        .copied()
        .collect()
}

#[test]
fn tract_runs_the_exported_model_as_candle_runs_the_policy() {
    let cfg = SimConfig {
        coalitions: 5,
        ..SimConfig::default()
    };
    let (obs, d) = recorded_observations(&cfg, 100);
    let file = policy_file(&obs, d, &cfg);
    let model = policy_to_onnx(&file).unwrap();

    let theirs = tract_actions(&model, &obs, d);
    let mut x = obs.clone();
    file.obs_norm.normalize(&mut x);
    let ours = file.policy.act_deterministic(&x, obs.len() / d).unwrap();

    assert_eq!(theirs.len(), ours.len());
    let worst = ours
        .iter()
        .zip(&theirs)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-5, "largest |tract − candle| = {worst:e}");
    // The test means something only if both clips were reached: actions at the bounds and
    // inside them, and observations normalised past ±10.
    let at_bound = ours.iter().filter(|a| a.abs() == 1.0).count();
    assert!(
        at_bound > 0 && at_bound < ours.len(),
        "{at_bound} of {}",
        ours.len()
    );
    let mut clipped = obs.clone();
    file.obs_norm.normalize(&mut clipped);
    assert!(clipped.iter().any(|v| v.abs() == 10.0));
}
