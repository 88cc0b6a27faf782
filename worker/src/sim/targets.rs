//! Drawing an episode's targets for the spec's `targets` selection: fixed scenario and path-test
//! targets, or random ones on rack faces (low within the UGV's reach, high above it).

use super::config::{Scenario, SimConfig, TargetSelection};
use super::episode::Target;
use super::rng::Rng;
use super::warehouse::{self, Warehouse};

/// Draws one episode's targets for `cfg.targets`.
pub fn draw_targets(cfg: &SimConfig, wh: &Warehouse, rng: &mut Rng) -> Vec<Target> {
    let reach = cfg.ugv.reach_height;
    let fixed = |p: [f32; 3]| Target {
        pos: p,
        high: p[2] > reach,
        reached: false,
    };
    let mut out = Vec::new();
    match &cfg.targets {
        TargetSelection::Fixed { positions } => out.extend(positions.iter().map(|&p| fixed(p))),
        TargetSelection::PathTest => {
            out.push(fixed([-5.0, -5.0, 5.0]));
            out.push(fixed([-5.0, -5.0, 1.0]));
        }
        TargetSelection::Random { low, high } => {
            let mut classes: Vec<bool> = std::iter::repeat_n(false, *low)
                .chain(std::iter::repeat_n(true, *high))
                .collect();
            rng.shuffle(&mut classes);
            for high in classes {
                let t = face_target(cfg, wh, rng, None, high, &out);
                out.push(t);
            }
        }
        TargetSelection::Scenario { scenario } => match scenario {
            Scenario::A => out.push(face_target(cfg, wh, rng, None, false, &out)),
            Scenario::B => out.push(face_target(cfg, wh, rng, None, true, &out)),
            Scenario::C | Scenario::D => {
                let z1 = rng.below(4);
                let z2 = if *scenario == Scenario::C {
                    z1
                } else {
                    (z1 + 1 + rng.below(3)) % 4
                };
                // Target order is random, as a human operator would get them.
                let low_first = rng.below(2) == 0;
                let (za, ha, zb, hb) = if low_first {
                    (z1, false, z2, true)
                } else {
                    (z1, true, z2, false)
                };
                let a = face_target(cfg, wh, rng, Some(za), ha, &out);
                out.push(a);
                let b = face_target(cfg, wh, rng, Some(zb), hb, &out);
                out.push(b);
            }
        },
    }
    out
}

/// A random point on a rack face (in `zone` if given), low or high, reachable along a clear
/// approach from its aisle and ≥ 1.5 m from the targets already drawn.
fn face_target(
    cfg: &SimConfig,
    wh: &Warehouse,
    rng: &mut Rng,
    zone: Option<usize>,
    high: bool,
    others: &[Target],
) -> Target {
    let reach = cfg.ugv.reach_height;
    let faces: Vec<_> = wh
        .faces()
        .iter()
        .filter(|f| zone.is_none_or(|z| f.zone == z))
        .collect();
    let mut last = None;
    for _ in 0..100 {
        let f = faces[rng.below(faces.len())];
        let x = rng.uniform(f.x0 + 0.8, f.x1 - 0.8);
        let z = if high {
            rng.uniform((reach + 1.3).max(2.5), warehouse::RACK_HEIGHT - 0.2)
        } else {
            rng.uniform(0.4, (reach - 0.1).max(0.45))
        };
        let t = Target {
            pos: [x, f.y, z],
            high,
            reached: false,
        };
        last = Some(t);
        let stand = f.y + f.normal_y * 0.8;
        let clear = wh.segment_clear([x, f.aisle_y], [x, stand], 0.45);
        let apart = others.iter().all(|o| {
            (o.pos[0] - x).powi(2) + (o.pos[1] - f.y).powi(2) + (o.pos[2] - z).powi(2) >= 2.25
        });
        if clear && apart {
            return t;
        }
    }
    // Unreachable in practice (most faces are clear); the last draw is still on a face.
    last.unwrap_or(Target {
        pos: [0.0, 0.0, 1.0],
        high,
        reached: false,
    })
}
