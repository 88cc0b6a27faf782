//! Seeded resets: same seed and actions ⇒ identical bytes; another seed ⇒ other targets.

use coalition_worker::sim::{Rng, SimConfig, VecSim};

fn run(seed: u64, steps: usize) -> (Vec<u8>, Vec<[f32; 3]>) {
    let cfg = SimConfig {
        coalitions: 3,
        max_steps: 120,
        ..SimConfig::default()
    };
    let mut s = VecSim::new(cfg, 2).expect("valid");
    let n = s.num_agents();
    let mut obs = vec![0.0; n * s.obs_dim()];
    s.reset(seed, &mut obs);
    let first_targets: Vec<[f32; 3]> = (0..2)
        .flat_map(|w| {
            let world = s.world(w);
            (0..3)
                .flat_map(|c| world.targets(c).iter().map(|t| t.pos).collect::<Vec<_>>())
                .collect::<Vec<_>>()
        })
        .collect();
    let mut bytes = Vec::new();
    let mut rng = Rng::new(99);
    let mut act = vec![0.0; n * 5];
    let (mut r, mut te, mut tr) = (vec![0.0; n], vec![false; n], vec![false; n]);
    for _ in 0..steps {
        for a in act.iter_mut() {
            *a = rng.uniform(-1.0, 1.0);
        }
        s.step(&act, &mut obs, &mut r, &mut te, &mut tr);
        bytes.extend(obs.iter().flat_map(|x| x.to_le_bytes()));
        bytes.extend(r.iter().flat_map(|x| x.to_le_bytes()));
        bytes.extend(
            s.finished()
                .iter()
                .flat_map(|i| i.episode_return.to_le_bytes()),
        );
    }
    (bytes, first_targets)
}

#[test]
fn same_seed_same_bytes_other_seed_other_targets() {
    let (a, ta) = run(11, 300);
    let (b, tb) = run(11, 300);
    assert!(a == b, "same seed and actions give identical bytes");
    let (c, tc) = run(12, 300);
    assert_eq!(ta, tb);
    assert_ne!(ta, tc, "another seed draws other targets");
    assert_ne!(a, c);
}
