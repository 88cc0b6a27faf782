//! Ray sensors: distances and hit classes, from the first observation on.

use crate::{quiet_cfg, sim, step};
use coalition_worker::sim::{ObsLayout, SimConfig, TargetSelection};

/// (normalised distance, class index) of ray `i` in a ray block.
fn ray(block: &[f32], i: usize) -> (f32, Option<usize>) {
    let r = &block[i * 5..i * 5 + 5];
    (r[0], r[1..].iter().position(|&x| x == 1.0))
}

#[test]
fn rays_measure_walls_agents_and_own_targets() {
    let cfg = SimConfig {
        targets: TargetSelection::Fixed {
            positions: vec![[6.0, 5.0, 0.3]],
        },
        ..quiet_cfg()
    };
    let l = ObsLayout::from_config(&cfg);
    let (mut s, mut obs) = sim(cfg, 6);
    let first = &obs[..l.ugv_proprio_offset()];
    assert!(
        (0..8).any(|i| ray(first, i).1.is_some()),
        "the first observation after reset sees the warehouse"
    );
    s.world_mut(0).teleport_ugv(0, 2.0, 2.6);
    step(&mut s, &mut obs, &[0.0; 5]);
    let ugv = &obs[..l.ugv_proprio_offset()];
    // Ray 4 points along −x: the cross wall's face is at x = 0.2.
    let (d, class) = ray(ugv, 4);
    assert!((d * 20.0 - 1.8).abs() < 0.02, "{}", d * 20.0);
    assert_eq!(class, Some(0), "obstacle");
    // Ray 6 points along −y: the y = 0 wall's face is at y = 0.2.
    let (d, class) = ray(ugv, 6);
    assert!((d * 20.0 - 2.4).abs() < 0.02, "{}", d * 20.0);
    assert_eq!(class, Some(0));
    // Ray 2 points along +y up the cross aisle: nothing within 20 m.
    assert_eq!(ray(ugv, 2), (1.0, None));
    // The docked UAV's lower ring sees its UGV just below.
    let uav = &obs[l.uav_rays_offset()..l.uav_proprio_offset()];
    let (d, class) = ray(uav, 16);
    assert!(d < 0.02);
    assert_eq!(class, Some(1), "UGV");
    // The coalition's target at (6, 5, 0.3), seen along +x... place the UGV in front of it.
    s.world_mut(0).teleport_ugv(0, 6.0, 3.0);
    step(&mut s, &mut obs, &[0.0; 5]);
    let ugv = &obs[..l.ugv_proprio_offset()];
    let (d, class) = ray(ugv, 2);
    assert_eq!(class, Some(3), "target");
    assert!((d * 20.0 - (2.0 - 0.25)).abs() < 0.05, "{}", d * 20.0);
}

#[test]
fn rays_see_only_own_unreached_targets() {
    // Both coalitions get a target at the same spot (fixed targets are per coalition).
    let cfg = SimConfig {
        coalitions: 2,
        targets: TargetSelection::Fixed {
            positions: vec![[6.0, 5.0, 0.3], [20.0, -19.0, 0.8]],
        },
        ..quiet_cfg()
    };
    let l = ObsLayout::from_config(&cfg);
    let (mut s, mut obs) = sim(cfg, 7);
    s.world_mut(0).teleport_ugv(1, 15.0, 9.0);
    // Coalition 0 reaches its target...
    s.world_mut(0).teleport_ugv(0, 6.0, 4.3);
    step(&mut s, &mut obs, &[0.0; 10]);
    assert!(s.world(0).targets(0)[0].reached);
    assert!(!s.world(0).targets(1)[0].reached);
    // ...and no longer sees a target there, although coalition 1's is still in place: its
    // ray reaches the rack face behind it.
    s.world_mut(0).teleport_ugv(0, 6.0, 3.0);
    step(&mut s, &mut obs, &[0.0; 10]);
    let (dist, class) = ray(&obs[..l.ugv_proprio_offset()], 2);
    assert_eq!(class, Some(0));
    assert!((dist * 20.0 - 2.0).abs() < 0.05, "{}", dist * 20.0);
    // Coalition 1 in the same spot sees its own target.
    s.world_mut(0).teleport_ugv(0, 15.0, 9.0);
    s.world_mut(0).teleport_ugv(1, 6.0, 3.0);
    step(&mut s, &mut obs, &[0.0; 10]);
    let d = l.dim();
    let (_, class) = ray(&obs[d..d + l.ugv_proprio_offset()], 2);
    assert_eq!(class, Some(3));
}

#[test]
fn the_route_hint_leads_the_ugv_to_its_target() {
    // Driving along the hint alone (velocity command towards it) reaches a low target in
    // another zone; the hint's length falls on the way, and the layout grows by 3 floats.
    let mut cfg = SimConfig {
        targets: TargetSelection::Fixed {
            positions: vec![[-12.0, 19.0, 0.8]],
        },
        ..quiet_cfg()
    };
    let plain = ObsLayout::from_config(&cfg).dim();
    cfg.sensors.route_hint = true;
    let l = ObsLayout::from_config(&cfg);
    assert_eq!(l.dim(), plain + 3);
    let (mut s, mut obs) = sim(cfg, 6);
    s.world_mut(0).teleport_ugv(0, 18.0, -2.6);
    step(&mut s, &mut obs, &[0.0; 5]);
    let h = l.route_hint_offset();
    let first_left = obs[h + 2];
    assert!(first_left > 1.0, "≈ 45 m of route / 25 m, got {first_left}");
    for t in 0..3000 {
        let (ux, uy) = (obs[h], obs[h + 1]);
        assert!(
            ((ux * ux + uy * uy).sqrt() - 1.0).abs() < 1e-4,
            "unit direction at {t}"
        );
        let p = s.world(0).coalition_state(0);
        // Velocity command 1.5 m/s along the hint, over a 0.5 s response.
        let a = [0, 1].map(|i| ((1.5 * obs[h + i] - p.ugv_vel[i]) / 2.0).clamp(-1.0, 1.0));
        let r = step(&mut s, &mut obs, &[a[0], a[1], 0.0, 0.0, -1.0]);
        if r.terminated[0] {
            assert!(t > 200, "reached after {t} steps");
            return;
        }
    }
    panic!(
        "the hint never led to the target; last hint {:?}",
        &obs[h..h + 3]
    );
}
