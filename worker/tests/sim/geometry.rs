//! Warehouse geometry: the four sub-zones connect only through the doorways, physically too.

use crate::{quiet_cfg, sim, step};
use coalition_worker::sim::warehouse::{DOOR_WIDTH, DOORWAYS, zone_of};
use coalition_worker::sim::{Layout, Warehouse};
use std::collections::VecDeque;

/// Flood fill over a 0.25 m grid of floor cells free for a UGV-sized body; returns every
/// pair of neighbouring free cells that lie in different sub-zones.
/// A pair of neighbouring floor cells (centres, m).
type CellPair = ([f32; 2], [f32; 2]);

fn zone_crossings(wh: &Warehouse) -> (usize, Vec<CellPair>) {
    let cell = 0.25;
    let n = (50.0 / cell) as i32;
    let at = |i: i32, j: i32| {
        [
            -25.0 + (i as f32 + 0.5) * cell,
            -25.0 + (j as f32 + 0.5) * cell,
        ]
    };
    let free = |i: i32, j: i32| {
        let p = at(i, j);
        (0..n).contains(&i) && (0..n).contains(&j) && wh.is_free(p[0], p[1], 0.3)
    };
    let start = ((12.0 + 25.0) / cell) as i32;
    let start_j = ((2.6 + 25.0) / cell) as i32;
    assert!(free(start, start_j));
    let mut seen = vec![false; (n * n) as usize];
    let mut q = VecDeque::from([(start, start_j)]);
    seen[(start * n + start_j) as usize] = true;
    let mut crossings = Vec::new();
    let mut zones = [false; 4];
    while let Some((i, j)) = q.pop_front() {
        let p = at(i, j);
        zones[zone_of(p[0], p[1])] = true;
        for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let (a, b) = (i + di, j + dj);
            if !free(a, b) {
                continue;
            }
            let pb = at(a, b);
            if zone_of(p[0], p[1]) != zone_of(pb[0], pb[1]) {
                crossings.push((p, pb));
            }
            if !seen[(a * n + b) as usize] {
                seen[(a * n + b) as usize] = true;
                q.push_back((a, b));
            }
        }
    }
    (zones.iter().filter(|z| **z).count(), crossings)
}

#[test]
fn sub_zones_connect_only_through_doorways() {
    for layout in [Layout::Simple, Layout::Complex] {
        let wh = Warehouse::new(layout);
        let (zones, crossings) = zone_crossings(&wh);
        assert_eq!(zones, 4, "{layout}: every sub-zone is reachable");
        assert!(!crossings.is_empty());
        for (a, _) in &crossings {
            let in_door = DOORWAYS.iter().any(|d| {
                (a[0] - d.center[0]).abs() <= DOOR_WIDTH / 2.0 + 0.3
                    && (a[1] - d.center[1]).abs() <= DOOR_WIDTH / 2.0 + 0.3
            });
            assert!(
                in_door,
                "{layout}: zone crossing at {a:?} is not in a doorway"
            );
        }
        // Every doorway is used.
        for d in DOORWAYS {
            assert!(crossings.iter().any(|(a, _)| {
                (a[0] - d.center[0]).abs() < 2.5 && (a[1] - d.center[1]).abs() < 2.5
            }));
        }
    }
}

#[test]
fn cross_wall_stops_the_ugv_and_the_doorway_lets_it_through() {
    let mut cfg = quiet_cfg();
    cfg.max_steps = 100;
    let (mut s, mut obs) = sim(cfg, 1);
    // Against the wall x = 0 at y = 5 (no doorway there).
    s.world_mut(0).teleport_ugv(0, 2.0, 5.0);
    let mut last = None;
    for _ in 0..100 {
        let r = step(&mut s, &mut obs, &[-1.0, 0.0, 0.0, 0.0, 0.0]);
        if let Some(info) = r.finished.first() {
            last = Some(info.clone());
        } else {
            let p = s.world(0).coalition_state(0).ugv_pos;
            assert!(p[0] > 0.55, "UGV pushed into the wall: x = {}", p[0]);
        }
    }
    let info = last.expect("truncated at max_steps");
    assert!(info.truncated && !info.terminated);
    assert_eq!(
        info.collisions.ugv_obstacle, 1,
        "a long contact counts once"
    );

    // Through the north doorway (x = 0, y = 12.5).
    s.world_mut(0).teleport_ugv(0, 2.0, 12.5);
    for _ in 0..60 {
        step(&mut s, &mut obs, &[-1.0, 0.0, 0.0, 0.0, 0.0]);
    }
    let p = s.world(0).coalition_state(0).ugv_pos;
    assert!(p[0] < -2.0, "UGV passed the doorway: {p:?}");
    assert_eq!(zone_of(p[0], p[1]), 1);
}
