//! How few steps a random-target episode allows, from route lengths alone (issue 8's "≤ 600
//! steps"), and what each plan pays in the paper's Table 1 step costs.
//!
//! For 200 coalition episodes (40 worlds of 5 coalitions, the paper's setting: one low and one
//! high random target each, random spawns) it measures the UGV's routes along the navigation
//! field (`sim::navigation`, the one the demonstrator drives by) and prices idealised plans:
//! constant speed from the first step, no acceleration, climb, docking or traffic. A plan
//! either never splits (the UGV carries the UAV to the high target's stand point) or lets the
//! UAV fly the last `r` metres of that route alone while the UGV drives on; of the two target
//! orders the faster one counts. Steps scale with the control rate, so both 20 Hz (`env.dt`
//! 0.05, the default) and 10 Hz (0.1) are printed.
//!
//! `cargo run --release -p coalition-worker --example steps_bound`

use coalition_worker::sim::navigation::{self, CostField, NavGrid};
use coalition_worker::sim::{SimConfig, Warehouse, World};
use std::sync::Arc;

/// Worlds measured (5 coalitions each).
const WORLDS: u64 = 40;
/// Step along a route when measuring it, m.
const STEP: f32 = 0.05;

/// Length of the route from `p` to `field`'s goal, m, and the points passed.
fn route(grid: &NavGrid, field: &CostField, mut p: [f32; 2]) -> Vec<[f32; 2]> {
    let mut out = vec![p];
    for _ in 0..20_000 {
        let s = grid.steer(field, p);
        let d = [s[0] - p[0], s[1] - p[1]];
        let n = d[0].hypot(d[1]);
        if n < 1e-3 {
            break;
        }
        let step = n.min(STEP);
        p = [p[0] + d[0] / n * step, p[1] + d[1] / n * step];
        out.push(p);
    }
    out
}

fn length(points: &[[f32; 2]]) -> f32 {
    points
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

/// The point of `points` with `r` metres of route left.
fn with_left(points: &[[f32; 2]], r: f32) -> [f32; 2] {
    let mut left = length(points);
    for w in points.windows(2) {
        if left <= r {
            return w[0];
        }
        left -= (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
    }
    *points.last().expect("a route has its start")
}

/// One coalition episode's routes, m.
struct Episode {
    /// Start → high stand point, as points.
    to_high: Vec<[f32; 2]>,
    /// Start → low stand point.
    to_low: f32,
    /// Low stand point → high stand point, as points.
    low_to_high: Vec<[f32; 2]>,
    /// Where the split of each `r` leaves the UGV → low stand point, by `r`.
    split_to_low: Vec<f32>,
}

/// A plan's time, s, and the UAV's time alone in the air, s.
fn plan(e: &Episode, i: usize, r: f32, v_g: f32, v_a: f32) -> (f32, f32) {
    // High target first: ride until r m are left, then the UAV flies them while the UGV drives
    // from the split point to the low target.
    let a = length(&e.to_high);
    let ra = r.min(a);
    let high_first = (a - ra) / v_g + (ra / v_a).max(e.split_to_low[i] / v_g);
    // Low target first, then towards the high one; the UAV flies the last r m.
    let d = length(&e.low_to_high);
    let rb = r.min(d);
    let low_first = (e.to_low + d - rb) / v_g + rb / v_a;
    if high_first <= low_first {
        (high_first, ra / v_a)
    } else {
        (low_first, rb / v_a)
    }
}

fn main() {
    let cfg = Arc::new(SimConfig {
        coalitions: 5,
        ..SimConfig::default()
    });
    let wh = Arc::new(Warehouse::new(cfg.layout));
    let grid = NavGrid::shared(&wh);
    let flights = [0.0f32, 18.0, 30.0, 45.0];
    let mut episodes = Vec::new();
    for seed in 0..WORLDS {
        let world = World::new(cfg.clone(), wh.clone(), seed);
        for c in 0..world.num_coalitions() {
            let start = world.coalition_state(c).ugv_pos;
            let targets = world.targets(c);
            let high = targets.iter().find(|t| t.high).expect("one high target");
            let low = targets.iter().find(|t| !t.high).expect("one low target");
            let (s_high, s_low) = (
                navigation::stand_point(&wh, high),
                navigation::stand_point(&wh, low),
            );
            let (f_high, f_low) = (grid.field(s_high), grid.field(s_low));
            let to_high = route(&grid, &f_high, [start[0], start[1]]);
            let split_to_low = flights
                .iter()
                .map(|&r| length(&route(&grid, &f_low, with_left(&to_high, r))))
                .collect();
            episodes.push((
                seed,
                Episode {
                    to_low: length(&route(&grid, &f_low, [start[0], start[1]])),
                    low_to_high: route(&grid, &f_high, s_low),
                    to_high,
                    split_to_low,
                },
            ));
        }
    }
    let (ugv_step, uav_step) = (cfg.reward.ugv_step, cfg.reward.uav_step);
    println!(
        "{} coalition episodes; step costs per step: UGV {ugv_step}, airborne UAV {uav_step}",
        episodes.len()
    );
    println!(
        "| speeds, m/s (UGV / UAV) | UAV flight r, m | mean steps at 20 Hz | p90 | the world's slowest coalition | step costs under Table 1 | mean steps at 10 Hz |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: |");
    let speeds = [
        ("1.8 / 2.2 (the demonstrator's cruise)", 1.8, 2.2),
        (
            "2 / 3 (the speed limits)",
            cfg.ugv.max_speed,
            cfg.uav.max_speed,
        ),
    ];
    for (name, v_g, v_a) in speeds {
        for (i, &r) in flights.iter().enumerate() {
            let plans: Vec<(u64, f32, f32)> = episodes
                .iter()
                .map(|(w, e)| {
                    let (t, fly) = plan(e, i, r, v_g, v_a);
                    (*w, t, fly)
                })
                .collect();
            let dt = cfg.dt;
            let mut steps: Vec<f32> = plans.iter().map(|p| p.1 / dt).collect();
            let n = steps.len() as f32;
            let mean = steps.iter().sum::<f32>() / n;
            let cost = plans
                .iter()
                .map(|p| ugv_step * p.1 / dt + uav_step * p.2 / dt)
                .sum::<f32>()
                / n;
            steps.sort_by(f32::total_cmp);
            let p90 = steps[(0.9 * n) as usize];
            let slowest = (0..WORLDS)
                .map(|w| {
                    plans
                        .iter()
                        .filter(|p| p.0 == w)
                        .map(|p| p.1 / dt)
                        .fold(0.0, f32::max)
                })
                .sum::<f32>()
                / WORLDS as f32;
            println!(
                "| {name} | {r} | {mean:.0} | {p90:.0} | {slowest:.0} | {cost:.1} | {:.0} |",
                mean / 2.0
            );
        }
    }
}
