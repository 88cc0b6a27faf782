//! Auto-reset in a shared world: each coalition's episode ends and restarts on its own;
//! `final_obs` keeps the last observation, `obs` holds the new episode's first one.

use crate::{sim, step};
use coalition_worker::sim::{ObsLayout, SimConfig, TargetSelection};

#[test]
fn a_finished_coalition_resets_alone_with_its_final_observation_kept() {
    let cfg = SimConfig {
        coalitions: 2,
        max_steps: 50,
        targets: TargetSelection::Fixed {
            positions: vec![[14.0, 5.0, 0.8]],
        },
        ..SimConfig::default()
    };
    let l = ObsLayout::from_config(&cfg);
    let d = l.dim();
    let (mut s, mut obs) = sim(cfg, 9);
    s.world_mut(0).teleport_ugv(1, 8.0, 16.0);
    step(&mut s, &mut obs, &[0.0; 10]);
    // Coalition 0 reaches its only target: terminated, reset; coalition 1 carries on.
    s.world_mut(0).teleport_ugv(0, 14.0, 4.3);
    let r = step(&mut s, &mut obs, &[0.0; 10]);
    assert_eq!(r.terminated, vec![true, false]);
    assert_eq!(r.truncated, vec![false, false]);
    assert_eq!(r.finished.len(), 1);
    let info = &r.finished[0];
    assert_eq!((info.world, info.coalition, info.agent), (0, 0, 0));
    assert!(info.success && info.terminated && info.steps == 2);
    let fin = &s.final_obs()[..d];
    let p = l.ugv_proprio_offset();
    // The final observation is at the target (x = 14, y = 4.3), the new one elsewhere.
    assert!((fin[p + 2] * 25.0 - 14.0).abs() < 0.05 && (fin[p + 3] * 25.0 - 4.3).abs() < 0.05);
    let new_pos = s.world(0).coalition_state(0).ugv_pos;
    assert!((obs[p + 2] * 25.0 - new_pos[0]).abs() < 1e-3);
    assert_ne!(&obs[..d], fin);
    // The reached flag is set in the final observation and cleared in the new one.
    let t = l.targets_offset();
    assert_eq!((fin[t + 7], fin[t + 8]), (1.0, 1.0));
    assert_eq!((obs[t + 7], obs[t + 8]), (0.0, 1.0));
    assert_eq!(s.world(0).coalition_state(0).steps, 0);
    assert_eq!(s.world(0).coalition_state(1).steps, 2);
    // Coalition 1 is truncated at max_steps (step 50), coalition 0 50 steps after its restart.
    let mut ends = Vec::new();
    for i in 3..=60 {
        let r = step(&mut s, &mut obs, &[0.0; 10]);
        for f in &r.finished {
            assert!(f.truncated && !f.terminated && !f.success);
            assert_eq!(f.steps, 50);
            ends.push((i, f.coalition));
        }
    }
    assert_eq!(ends, vec![(50, 1), (52, 0)], "each runs its own 50 steps");
}

#[test]
fn a_fixed_spawn_starts_every_episode_at_its_point_with_the_uav_docked() {
    use coalition_worker::sim::SpawnSelection;
    let cfg = SimConfig {
        spawn: SpawnSelection::Fixed { x: -7.0, y: -2.6 },
        targets: TargetSelection::PathTest,
        ..SimConfig::default()
    };
    for seed in [1, 2, 3, 4] {
        let (s, _) = sim(cfg.clone(), seed);
        let st = s.world(0).coalition_state(0);
        // Jitter ±0.3 m in x and y, never more.
        assert!((st.ugv_pos[0] + 7.0).abs() <= 0.3 && (st.ugv_pos[1] + 2.6).abs() <= 0.3);
        assert!(st.docked && (st.uav_pos[0] - st.ugv_pos[0]).abs() < 1e-4);
    }
}
