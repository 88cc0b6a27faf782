//! Each reward event fires exactly when it should, with its configured value.

use crate::{sim, step};
use coalition_worker::sim::{RewardTable, SimConfig, TargetSelection, VecSim};

fn cfg(positions: Vec<[f32; 3]>, coalitions: usize) -> SimConfig {
    SimConfig {
        reward: T,
        coalitions,
        targets: TargetSelection::Fixed { positions },
        ..SimConfig::default()
    }
}

fn start(positions: Vec<[f32; 3]>, coalitions: usize) -> (VecSim, Vec<f32>) {
    let (mut s, obs) = sim(cfg(positions, coalitions), 5);
    for c in 0..coalitions {
        s.world_mut(0).teleport_ugv(c, 8.0 + 6.0 * c as f32, 2.6);
    }
    (s, obs)
}

const FAR: [f32; 3] = [20.0, -19.0, 0.8];
/// Distinct values, so every sum identifies its events.
const T: RewardTable = RewardTable {
    ugv_step: -0.125,
    uav_step: -0.5,
    ugv_target: 7.0,
    uav_bad_target: -11.0,
    uav_good_target: 13.0,
    uav_obstacle_collision: -17.0,
    uav_agent_collision: -19.0,
    ugv_obstacle_collision: -23.0,
    ugv_agent_collision: -29.0,
    final_reward: 31.0,
};

#[test]
fn step_costs_ugv_always_uav_only_airborne() {
    let (mut s, mut obs) = start(vec![FAR], 1);
    let r = step(&mut s, &mut obs, &[0.0; 5]);
    assert_eq!(r.rewards[0], T.ugv_step, "a docked UAV rides for free");
    let r = step(&mut s, &mut obs, &[0.0, 0.0, 0.0, 0.0, 1.0]);
    assert_eq!(
        r.rewards[0],
        T.ugv_step + T.uav_step,
        "take-off step is airborne"
    );
    let r = step(&mut s, &mut obs, &[0.0; 5]);
    assert_eq!(r.rewards[0], T.ugv_step + T.uav_step);
}

#[test]
fn targets_pay_once_and_the_last_pays_the_final_reward() {
    let (mut s, mut obs) = start(vec![[14.0, 5.0, 0.8], [8.0, 5.0, 0.8]], 1);
    s.world_mut(0).teleport_ugv(0, 14.0, 4.3);
    let r = step(&mut s, &mut obs, &[0.0; 5]);
    assert_eq!(r.rewards[0], T.ugv_step + T.ugv_target);
    assert!(!r.terminated[0]);
    let r = step(&mut s, &mut obs, &[0.0; 5]);
    assert_eq!(r.rewards[0], T.ugv_step, "a reached target pays once");
    s.world_mut(0).teleport_ugv(0, 8.0, 4.3);
    let r = step(&mut s, &mut obs, &[0.0; 5]);
    assert_eq!(r.rewards[0], T.ugv_step + T.ugv_target + T.final_reward);
    assert!(r.terminated[0] && !r.truncated[0]);
    let info = &r.finished[0];
    assert!(info.success);
    assert_eq!(info.steps, 3);
    assert_eq!(info.targets_reached, 2);
    let expected = 3.0 * T.ugv_step + 2.0 * T.ugv_target + T.final_reward;
    assert!((info.episode_return - expected).abs() < 1e-4);
}

#[test]
fn uav_good_and_bad_targets() {
    let (mut s, mut obs) = start(vec![[10.0, 5.0, 3.0], [14.0, 5.0, 0.8], FAR], 1);
    // Bad (low) target: fires on entering its radius, not while staying inside.
    s.world_mut(0).teleport_uav(0, [14.0, 4.5, 0.8]);
    let r = step(&mut s, &mut obs, &[0.0; 5]);
    assert_eq!(r.rewards[0], T.ugv_step + T.uav_step + T.uav_bad_target);
    let r = step(&mut s, &mut obs, &[0.0; 5]);
    assert_eq!(r.rewards[0], T.ugv_step + T.uav_step);
    assert!(
        !s.world(0).targets(0)[1].reached,
        "the UAV does not take the UGV's target"
    );
    // Good (high) target.
    s.world_mut(0).teleport_uav(0, [10.0, 4.5, 3.0]);
    let r = step(&mut s, &mut obs, &[0.0; 5]);
    assert_eq!(r.rewards[0], T.ugv_step + T.uav_step + T.uav_good_target);
    assert!(s.world(0).targets(0)[0].reached);
    // Leaving and re-entering the bad target's radius fires again.
    s.world_mut(0).teleport_uav(0, [14.0, 3.0, 0.8]);
    step(&mut s, &mut obs, &[0.0; 5]);
    s.world_mut(0).teleport_uav(0, [14.0, 4.5, 0.8]);
    let r = step(&mut s, &mut obs, &[0.0; 5]);
    assert_eq!(r.rewards[0], T.ugv_step + T.uav_step + T.uav_bad_target);
}

#[test]
fn collisions_fire_at_contact_start_once() {
    let (mut s, mut obs) = start(vec![FAR], 1);
    // UGV drives into the rack face at y = 5 and keeps pushing for 60 steps.
    let mut total = 0.0;
    let mut hits = 0;
    for _ in 0..60 {
        let r = step(&mut s, &mut obs, &[0.0, 1.0, 0.0, 0.0, 0.0]);
        total += r.rewards[0];
        if r.rewards[0] == T.ugv_step + T.ugv_obstacle_collision {
            hits += 1;
        } else {
            assert_eq!(r.rewards[0], T.ugv_step);
        }
    }
    assert_eq!(hits, 1);
    assert!((total - (60.0 * T.ugv_step + T.ugv_obstacle_collision)).abs() < 1e-3);

    // UAV flies into the same rack face higher up.
    s.world_mut(0).teleport_uav(0, [12.0, 4.0, 3.0]);
    let mut hits = 0;
    for _ in 0..40 {
        let r = step(&mut s, &mut obs, &[0.0, 0.0, 0.0, 0.5, 0.0]);
        if r.rewards[0] == T.ugv_step + T.uav_step + T.uav_obstacle_collision {
            hits += 1;
        } else {
            assert_eq!(r.rewards[0], T.ugv_step + T.uav_step);
        }
    }
    assert_eq!(hits, 1);
}

#[test]
fn agent_collisions_hit_both_coalitions() {
    let (mut s, mut obs) = start(vec![FAR], 2);
    // UGV 0 at x = 8 and UGV 1 at x = 14 drive towards each other along y = 2.6.
    let mut hits = [0, 0];
    for _ in 0..60 {
        let r = step(
            &mut s,
            &mut obs,
            &[1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0],
        );
        for (c, (hit, reward)) in hits.iter_mut().zip(&r.rewards).enumerate() {
            if *reward == T.ugv_step + T.ugv_agent_collision {
                *hit += 1;
            } else {
                assert_eq!(*reward, T.ugv_step, "coalition {c}");
            }
        }
    }
    assert_eq!(hits, [1, 1]);
    let a = s.world(0).coalition_state(0).ugv_pos;
    let b = s.world(0).coalition_state(1).ugv_pos;
    assert!(
        b[0] - a[0] > 0.7,
        "bodies do not pass through each other: {a:?} {b:?}"
    );
}
