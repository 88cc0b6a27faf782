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

/// `steps` random steps of 3 worlds × 2 coalitions, the worlds stepped in `parts` groups
/// ([`VecSim::groups`], as a rollout does), every group's rows of one step written into the
/// whole batch's buffers; the bytes of observations, final observations, rewards, flags and
/// finished episodes (agent index and return) per step.
fn run_in_groups(parts: Option<usize>, steps: usize) -> Vec<u8> {
    let cfg = SimConfig {
        coalitions: 2,
        max_steps: 60,
        ..SimConfig::default()
    };
    let mut s = VecSim::new(cfg, 3).expect("valid");
    let (n, d) = (s.num_agents(), s.obs_dim());
    let mut obs = vec![0.0; n * d];
    s.reset(5, &mut obs);
    let mut rng = Rng::new(7);
    let mut act = vec![0.0; n * 5];
    let (mut r, mut te, mut tr) = (vec![0.0; n], vec![false; n], vec![false; n]);
    let mut fin = vec![0.0; n * d];
    let mut bytes = Vec::new();
    for _ in 0..steps {
        act.iter_mut().for_each(|a| *a = rng.uniform(-1.0, 1.0));
        let mut finished = Vec::new();
        match parts {
            None => {
                s.step(&act, &mut obs, &mut r, &mut te, &mut tr);
                fin.copy_from_slice(s.final_obs());
                finished.extend(s.finished().iter().map(|e| (e.agent, e.episode_return)));
            }
            Some(parts) => {
                for mut g in s.groups(parts) {
                    let rows = g.first_agent()..g.first_agent() + g.num_agents();
                    let (od, ad) = (rows.start * d..rows.end * d, rows.start * 5..rows.end * 5);
                    g.step(
                        &act[ad],
                        &mut obs[od.clone()],
                        &mut r[rows.clone()],
                        &mut te[rows.clone()],
                        &mut tr[rows],
                    );
                    fin[od].copy_from_slice(g.final_obs());
                    finished.extend(g.finished().iter().map(|e| (e.agent, e.episode_return)));
                }
            }
        }
        bytes.extend(
            obs.iter()
                .chain(&fin)
                .chain(&r)
                .flat_map(|x| x.to_le_bytes()),
        );
        bytes.extend(te.iter().chain(&tr).map(|&b| b as u8));
        for (agent, ret) in finished {
            bytes.extend((agent as u64).to_le_bytes());
            bytes.extend(ret.to_le_bytes());
        }
    }
    bytes
}

#[test]
fn worlds_stepped_in_groups_give_the_whole_batchs_bytes() {
    // 150 steps: every world ends an episode (max_steps 60) at least twice.
    let whole = run_in_groups(None, 150);
    for parts in [1, 2, 3, 8] {
        assert!(run_in_groups(Some(parts), 150) == whole, "{parts} groups");
    }
}
