//! Agents: reach, ride-on docking and take-off, the battery.

use crate::{quiet_cfg, sim, step};
use coalition_worker::sim::{SimConfig, TargetSelection};

const IDLE: [f32; 5] = [0.0; 5];

#[test]
fn high_targets_are_out_of_the_ugv_reach_low_ones_are_not() {
    let cfg = SimConfig {
        targets: TargetSelection::Fixed {
            positions: vec![[10.0, 5.0, 3.0], [14.0, 5.0, 0.8]],
        },
        ..SimConfig::default()
    };
    let (mut s, mut obs) = sim(cfg, 2);
    assert!(s.world(0).targets(0)[0].high && !s.world(0).targets(0)[1].high);
    // Right under the high target, against the rack face.
    s.world_mut(0).teleport_ugv(0, 10.0, 4.3);
    for _ in 0..20 {
        step(&mut s, &mut obs, &IDLE);
    }
    assert!(
        !s.world(0).targets(0)[0].reached,
        "UGV cannot reach a high target"
    );
    s.world_mut(0).teleport_ugv(0, 14.0, 4.3);
    step(&mut s, &mut obs, &IDLE);
    assert!(s.world(0).targets(0)[1].reached, "UGV reaches a low target");
}

#[test]
fn docking_carries_the_uav_and_take_off_releases_it() {
    let (mut s, mut obs) = sim(quiet_cfg(), 3);
    s.world_mut(0).teleport_ugv(0, 8.0, 2.6);
    // Docked: the UAV moves with the UGV.
    for _ in 0..30 {
        step(&mut s, &mut obs, &[1.0, 0.0, 0.0, 0.0, 0.0]);
    }
    let st = s.world(0).coalition_state(0);
    assert!(st.docked);
    assert!(st.ugv_pos[0] > 9.0);
    assert!((st.uav_pos[0] - st.ugv_pos[0]).abs() < 1e-4);
    assert!((st.uav_pos[1] - st.ugv_pos[1]).abs() < 1e-4);
    assert!(st.uav_pos[2] > st.ugv_pos[2]);
    // Stop the UGV.
    for _ in 0..20 {
        let v = s.world(0).coalition_state(0).ugv_vel;
        step(
            &mut s,
            &mut obs,
            &[(-v[0] * 2.0).clamp(-1.0, 1.0), 0.0, 0.0, 0.0, 0.0],
        );
    }
    let v = s.world(0).coalition_state(0).ugv_vel;
    assert!(v[0].abs() < 0.2, "{v:?}");
    // A weak upward command does not take off; a clear one does.
    step(&mut s, &mut obs, &[0.0, 0.0, 0.0, 0.0, 0.3]);
    assert!(s.world(0).coalition_state(0).docked);
    step(&mut s, &mut obs, &[0.0, 0.0, 0.0, 0.0, 1.0]);
    let st = s.world(0).coalition_state(0);
    assert!(!st.docked);
    let x_takeoff = st.uav_pos[0];
    // Released: the UGV drives off, the UAV stays (it only had the UGV's small velocity).
    for _ in 0..40 {
        let uav_vz = s.world(0).coalition_state(0).uav_vel[2];
        step(
            &mut s,
            &mut obs,
            &[1.0, 0.0, 0.0, 0.0, (-uav_vz).clamp(-1.0, 1.0)],
        );
    }
    let st = s.world(0).coalition_state(0);
    assert!(!st.docked);
    assert!(st.ugv_pos[0] - st.uav_pos[0] > 2.0, "{st:?}");
    assert!((st.uav_pos[0] - x_takeoff).abs() < 0.5, "{st:?}");
    assert!(st.uav_pos[2] > 0.7, "UAV is airborne: {st:?}");

    // Docking: hover just above the stopped UGV and descend slowly.
    for _ in 0..40 {
        let v = s.world(0).coalition_state(0).ugv_vel;
        step(
            &mut s,
            &mut obs,
            &[(-v[0] * 2.0).clamp(-1.0, 1.0), 0.0, 0.0, 0.0, 0.0],
        );
    }
    let g = s.world(0).coalition_state(0).ugv_pos;
    s.world_mut(0)
        .teleport_uav(0, [g[0] + 0.2, g[1], g[2] + 0.7]);
    let mut docked_at = None;
    for i in 0..30 {
        let vz = s.world(0).coalition_state(0).uav_vel[2];
        let az = (-0.5 - vz).clamp(-1.0, 1.0) * 0.5;
        step(&mut s, &mut obs, &[0.0, 0.0, 0.0, 0.0, az.min(-0.01)]);
        if s.world(0).coalition_state(0).docked {
            docked_at = Some(i);
            break;
        }
    }
    assert!(docked_at.is_some(), "UAV docked");
    for _ in 0..20 {
        step(&mut s, &mut obs, &[0.0, 1.0, 0.0, 0.0, 0.0]);
    }
    let st = s.world(0).coalition_state(0);
    assert!(st.docked);
    assert!((st.uav_pos[1] - st.ugv_pos[1]).abs() < 1e-4);
}

#[test]
fn an_empty_battery_disables_the_uav_until_its_ugv_picks_it_up() {
    let mut cfg = quiet_cfg();
    cfg.battery.capacity_s = 1.0; // 20 airborne steps
    cfg.max_steps = 200;
    let (mut s, mut obs) = sim(cfg, 4);
    s.world_mut(0).teleport_ugv(0, 12.0, 2.6);
    step(&mut s, &mut obs, &[0.0, 0.0, 0.0, 0.0, 1.0]);
    let mut disabled_at = None;
    for i in 0..100 {
        let st = s.world(0).coalition_state(0);
        // Climb to 2 m and hover there while the UGV drives 2 m away (+x) and stops.
        let az = ((2.0 - st.uav_pos[2]) - st.uav_vel[2]).clamp(-1.0, 1.0);
        let ax = ((14.0 - st.ugv_pos[0]) - st.ugv_vel[0]).clamp(-1.0, 1.0);
        let r = step(&mut s, &mut obs, &[ax, 0.0, 0.0, 0.0, az]);
        assert!(r.finished.is_empty());
        let st = s.world(0).coalition_state(0);
        if st.uav_disabled && disabled_at.is_none() {
            disabled_at = Some(i);
        }
        if i > 80 {
            assert!(
                st.uav_disabled && !st.docked,
                "disabled away from the UGV: {st:?}"
            );
            assert!(st.uav_pos[2] < 0.2, "forced landing on the floor: {st:?}");
        }
    }
    assert!(
        disabled_at.is_some_and(|i| (17..=21).contains(&i)),
        "{disabled_at:?}"
    );
    // The UGV drives back over the landed UAV: picked up, docked, recharging.
    let mut picked = false;
    for _ in 0..60 {
        let st = s.world(0).coalition_state(0);
        let ax = ((st.uav_pos[0] - st.ugv_pos[0]) - st.ugv_vel[0]).clamp(-1.0, 1.0);
        step(&mut s, &mut obs, &[ax, 0.0, 0.0, 0.0, -1.0]);
        let st = s.world(0).coalition_state(0);
        if st.docked {
            assert!(
                !st.uav_disabled && st.battery_s > 0.0 && st.battery_s < 1.0,
                "{st:?}"
            );
            picked = true;
            break;
        }
    }
    assert!(picked, "{:?}", s.world(0).coalition_state(0));
    let mut info = None;
    for _ in 0..200 {
        if let Some(f) = step(&mut s, &mut obs, &[0.0; 5]).finished.first() {
            info = Some(f.clone());
            break;
        }
    }
    let info = info.expect("episode ended");
    assert!(info.battery_failure);
    assert!(
        (19..=21).contains(&info.uav_airborne_steps),
        "{}",
        info.uav_airborne_steps
    );
    // The next episode starts with a full battery and a docked, enabled UAV.
    let st = s.world(0).coalition_state(0);
    assert!(st.docked && !st.uav_disabled && st.battery_s == 1.0);
}
