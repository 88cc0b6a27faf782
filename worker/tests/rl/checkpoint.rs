//! A run resumed from a checkpoint produces the same metrics as the uninterrupted run.

use coalition_worker::rl::{Algorithm, VecSink, keys, policy};

use crate::toy::{toy_config, toy_trainer};

/// Every metric but the wall-clock ones (throughput, timers), bit for bit.
pub fn comparable(s: &VecSink) -> Vec<(u64, String, u64)> {
    s.records
        .iter()
        .filter(|r| !keys::is_wall_clock(&r.1))
        .map(|r| (r.0, r.1.clone(), r.2.to_bits()))
        .collect()
}

#[test]
fn resumed_run_continues_the_same_curve() {
    resumes_on_the_same_curve(toy_config(Algorithm::Iadrl, 3));
}

#[test]
fn resumed_dagger_run_keeps_its_labelled_states() {
    // The labelled rows are part of the state: without them the BC minibatches would differ.
    let mut cfg = toy_config(Algorithm::Bc, 3);
    cfg.bc.dagger_rows = 500;
    resumes_on_the_same_curve(cfg);
}

fn resumes_on_the_same_curve(mut cfg: coalition_worker::rl::ExperimentConfig) {
    cfg.checkpoint_interval = 2;
    cfg.eval_interval = 2;
    cfg.eval_episodes = 4;
    cfg.budget_env_steps = 64 * 3 * 6;
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("ck.safetensors");

    // Uninterrupted: 6 iterations; remember iterations 5–6.
    let mut a = toy_trainer(cfg.clone());
    let mut full = VecSink::default();
    for _ in 0..4 {
        a.run_iteration(&mut full).unwrap();
    }
    let mut tail_a = VecSink::default();
    while !a.is_done() {
        a.run_iteration(&mut tail_a).unwrap();
    }

    // Interrupted after iteration 4 (a checkpoint boundary), resumed in a fresh trainer.
    let mut b = toy_trainer(cfg.clone());
    let mut first = VecSink::default();
    for _ in 0..4 {
        let s = b.run_iteration(&mut first).unwrap();
        if s.iteration == 4 {
            assert!(s.checkpoint_due);
        }
    }
    assert_eq!(comparable(&first), comparable(&full));
    b.save_checkpoint(&ck).unwrap();
    drop(b);
    let mut c = toy_trainer(cfg.clone());
    c.load_checkpoint(&ck).unwrap();
    assert_eq!((c.iteration(), c.env_steps()), (4, 64 * 3 * 4));
    let mut tail_c = VecSink::default();
    while !c.is_done() {
        c.run_iteration(&mut tail_c).unwrap();
    }
    assert!(!tail_a.records.is_empty());
    assert_eq!(comparable(&tail_c), comparable(&tail_a));
}

/// Each iteration says where its wall time went, per phase that ran, and those timers (with
/// `charts/SPS`) are the only keys the comparisons above leave out.
#[test]
fn every_iteration_times_its_phases() {
    let mut cfg = toy_config(Algorithm::Iadrl, 3);
    cfg.eval_interval = 2;
    cfg.eval_episodes = 2;
    cfg.budget_env_steps = 64 * 3 * 2;
    let mut t = toy_trainer(cfg);
    let mut sink = VecSink::default();
    while !t.is_done() {
        t.run_iteration(&mut sink).unwrap();
    }
    let count = |k: &str| sink.records.iter().filter(|r| r.1 == k).count();
    for k in [
        keys::TIME_ROLLOUT,
        keys::TIME_DISCRIMINATOR,
        keys::TIME_POLICY_UPDATE,
    ] {
        assert_eq!(count(k), 2, "{k}");
    }
    // Evaluation ran once (at iteration 2); no DAgger, no warm start in this spec.
    assert_eq!(count(keys::TIME_EVAL), 1);
    assert_eq!(
        count(keys::TIME_DAGGER_PROBE) + count(keys::TIME_BC_PRETRAIN),
        0
    );
    // The wall-clock keys a run records are exactly the throughput and the phases that ran.
    let mut wall: Vec<&str> = sink
        .records
        .iter()
        .filter(|r| keys::is_wall_clock(&r.1))
        .map(|r| r.1.as_str())
        .collect();
    wall.sort();
    wall.dedup();
    let mut want = vec![
        keys::SPS,
        keys::TIME_ROLLOUT,
        keys::TIME_DISCRIMINATOR,
        keys::TIME_POLICY_UPDATE,
        keys::TIME_EVAL,
    ];
    want.sort();
    assert_eq!(wall, want);
    assert!(!keys::is_wall_clock(keys::POLICY_LOSS));
    assert!(
        sink.records
            .iter()
            .filter(|r| r.1.starts_with("timers/"))
            .all(|r| r.2 >= 0.0)
    );
}

#[test]
fn checkpoint_for_another_config_is_refused_and_corrupt_files_too() {
    let cfg = toy_config(Algorithm::Ppo, 2);
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("ck.safetensors");
    let mut a = toy_trainer(cfg.clone());
    a.run_iteration(&mut VecSink::default()).unwrap();
    a.save_checkpoint(&ck).unwrap();
    let mut other = cfg.clone();
    other.ppo.clip_coef = 0.1;
    let mut b = toy_trainer(other);
    let e = b.load_checkpoint(&ck).unwrap_err();
    assert!(e.to_string().contains("another experiment config"), "{e}");
    // Truncated file.
    let bytes = std::fs::read(&ck).unwrap();
    std::fs::write(&ck, &bytes[..bytes.len() / 2]).unwrap();
    let mut c = toy_trainer(cfg);
    assert!(c.load_checkpoint(&ck).is_err());
}

#[test]
fn exported_policy_reloads_with_the_same_actions() {
    let cfg = toy_config(Algorithm::Ppo, 2);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("policy.safetensors");
    let mut a = toy_trainer(cfg);
    a.run_iteration(&mut VecSink::default()).unwrap();
    a.export_policy(&path).unwrap();
    let f = policy::load(&path).unwrap();
    assert_eq!(f.metadata["format"], policy::POLICY_FORMAT);
    assert_eq!(f.metadata["hidden"], "[32,32]");
    let raw = [0.3f32, -0.2, 0.5, 0.1, -0.9, 0.4, 0.2, -0.6];
    let act = |p: &policy::Policy, n: &coalition_worker::rl::normalizer::ObsNormalizer| {
        let mut x = raw.to_vec();
        n.normalize(&mut x);
        p.act_deterministic(&x, 2).unwrap()
    };
    let want = act(a.policy(), a.obs_normalizer());
    let got = act(&f.policy, &f.obs_norm);
    for (w, g) in want.iter().zip(&got) {
        assert!((w - g).abs() < 1e-6, "{want:?} vs {got:?}");
    }
}
