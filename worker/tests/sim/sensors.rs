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

/// Both ray casters over the same episodes: random actions, random spawns and targets, five
/// coalitions, both layouts, and ray sets that point every which way (odd counts, other
/// elevations). The scene caster must report rapier's distances (to 1e-5 m) and classes.
#[test]
fn the_scene_caster_sees_what_rapiers_query_pipeline_sees() {
    use coalition_worker::sim::RayCaster;
    use coalition_worker::sim::{Layout, Rng, VecSim};
    let mut rng = Rng::new(11);
    let (mut rays, mut worst) = (0usize, 0.0f32);
    for (layout, ugv_rays, uav_rays, elevation) in [
        (Layout::Simple, 8, 8, 45.0),
        (Layout::Complex, 8, 8, 45.0),
        (Layout::Simple, 13, 11, 30.0),
        (Layout::Complex, 17, 7, 63.0),
    ] {
        let mut cfg = SimConfig {
            layout,
            coalitions: 5,
            targets: TargetSelection::Random { low: 2, high: 2 },
            max_steps: 150,
            ..SimConfig::default()
        };
        cfg.sensors.ugv_rays = ugv_rays;
        cfg.sensors.uav_rays_per_ring = uav_rays;
        cfg.sensors.uav_ring_elevation_deg = elevation;
        let l = ObsLayout::from_config(&cfg);
        let mut sims = [RayCaster::Scene, RayCaster::Rapier].map(|caster| {
            let mut s = VecSim::new(cfg.clone(), 2).expect("valid config");
            for w in 0..2 {
                s.world_mut(w).set_ray_caster(caster);
            }
            s
        });
        let (n, d) = (sims[0].num_agents(), sims[0].obs_dim());
        let mut obs = [vec![0.0; n * d], vec![0.0; n * d]];
        for (s, o) in sims.iter_mut().zip(obs.iter_mut()) {
            s.reset(5, o);
        }
        for t in 0..400 {
            if t > 0 {
                let act: Vec<f32> = (0..n * 5).map(|_| rng.uniform(-1.0, 1.0)).collect();
                for (s, o) in sims.iter_mut().zip(obs.iter_mut()) {
                    step(s, o, &act);
                }
            }
            for (a, b) in obs[0].chunks_exact(d).zip(obs[1].chunks_exact(d)) {
                assert_eq!(
                    a[l.ugv_proprio_offset()..l.uav_rays_offset()],
                    b[l.ugv_proprio_offset()..l.uav_rays_offset()],
                    "same physics"
                );
                for block in [
                    0..l.ugv_proprio_offset(),
                    l.uav_rays_offset()..l.uav_proprio_offset(),
                ] {
                    for (i, (ra, rb)) in a[block.clone()]
                        .chunks_exact(5)
                        .zip(b[block].chunks_exact(5))
                        .enumerate()
                    {
                        let gap = (ra[0] - rb[0]).abs() * cfg.sensors.range;
                        worst = worst.max(gap);
                        assert!(
                            gap <= 1e-5,
                            "{layout:?} step {t} ray {i}: {ra:?} vs rapier {rb:?}"
                        );
                        assert_eq!(ra[1..], rb[1..], "{layout:?} step {t} ray {i}: class");
                        rays += 1;
                    }
                }
            }
        }
    }
    assert!(rays > 500_000, "{rays} rays compared");
    eprintln!("{rays} rays compared, largest distance difference {worst} m");
}

/// The same with the demonstrator driving (Fig. 12 task), so that targets are reached: a
/// target stops being seen on the very step it is reached, by either caster.
#[test]
fn both_casters_stop_seeing_a_target_on_the_step_it_is_reached() {
    use coalition_worker::demo::Demonstrator;
    use coalition_worker::sim::RayCaster;
    use coalition_worker::sim::{SpawnSelection, VecSim};
    let cfg = SimConfig {
        targets: TargetSelection::PathTest,
        spawn: SpawnSelection::Fixed { x: -7.0, y: -2.6 },
        max_steps: 600,
        ..SimConfig::default()
    };
    let mut sims = [RayCaster::Scene, RayCaster::Rapier].map(|caster| {
        let mut s = VecSim::new(cfg.clone(), 1).expect("valid config");
        s.world_mut(0).set_ray_caster(caster);
        s
    });
    let d = sims[0].obs_dim();
    let mut obs = [vec![0.0; d], vec![0.0; d]];
    for (s, o) in sims.iter_mut().zip(obs.iter_mut()) {
        s.reset(3, o);
    }
    let mut demo = Demonstrator::new();
    let mut completed = 0;
    for t in 0..1500 {
        let a = demo.act(sims[0].world(0), 0);
        for (s, o) in sims.iter_mut().zip(obs.iter_mut()) {
            let r = step(s, o, &a);
            completed += r.finished.iter().filter(|e| e.success).count();
        }
        assert_eq!(obs[0], obs[1], "step {t}");
    }
    assert!(
        completed >= 4,
        "{completed} completed episodes (of both sims)"
    );
}
