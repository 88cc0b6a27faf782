//! The sensors' ray casts without rapier's query pipeline: every collider a ray can see is an
//! axis-aligned box (walls, racks, pillars, pallets, floor, ceiling, and the agents, whose
//! rotations are locked) or a ball (targets), so a scan of the few dozen boxes within range,
//! all of an agent's rays at once in SIMD lanes, beats a BVH walk per ray.
//!
//! Each test is parry's own arithmetic (the box's local frame, `1 / d` per axis, the same
//! min/max order), so the distances equal rapier's bit for bit. A zero direction component
//! gives an infinite `1 / d`; with `f32::max`/`min` ignoring the NaN of `0 · ∞`, that is
//! exactly parry's separate "origin inside the slab" test.

use std::sync::{Arc, Mutex};

use super::config::Layout;
use super::obs::HitClass;
use super::warehouse::{BuiltOnce, CEILING, HALF_SIZE, Warehouse, built_once};
use rapier3d::prelude::Vector;

/// Axis-aligned boxes as centres and half-extents, one array per coordinate.
#[derive(Clone, Debug, Default)]
struct Boxes {
    c: [Vec<f32>; 3],
    h: [Vec<f32>; 3],
}

impl Boxes {
    fn push(&mut self, c: [f32; 3], h: [f32; 3]) {
        for i in 0..3 {
            self.c[i].push(c[i]);
            self.h[i].push(h[i]);
        }
    }
}

/// The static part of a warehouse's ray scene: its boxes, the floor and the ceiling, with
/// the same centres and half-extents as their rapier colliders (`World::reset`).
///
/// Boxes are visited nearest first, so that each chunk of rays soon knows how far it can
/// still see and skips the rest: per 1 m floor cell, the indices of the boxes within range of
/// some point of the cell, floor and ceiling first (they end most inclined rays), the others
/// by their distance from the cell's centre.
#[derive(Clone, Debug)]
pub struct StaticScene {
    boxes: Boxes,
    range: f32,
    /// `order[offsets[c]..offsets[c + 1]]`: cell `c`'s boxes.
    offsets: Vec<usize>,
    order: Vec<u16>,
    /// Every box, for an origin off the floor grid.
    all: Vec<u16>,
}

/// Floor cells per side (1 m cells).
const CELLS: usize = 2 * HALF_SIZE as usize;

impl StaticScene {
    /// The scene of `wh` for rays of length `range`.
    pub fn new(wh: &Warehouse, range: f32) -> Self {
        let mut boxes = Boxes::default();
        let h = HALF_SIZE;
        boxes.push([0.0, 0.0, -0.5], [h, h, 0.5]);
        boxes.push([0.0, 0.0, CEILING + 0.5], [h, h, 0.5]);
        for b in wh.boxes() {
            boxes.push(b.center(), b.half_extents());
        }
        let n = boxes.c[0].len();
        // Horizontal distance from the point (x, y) to box b's footprint.
        let gap = |b: usize, x: f32, y: f32| {
            let e = |k: usize, p: f32| ((p - boxes.c[k][b]).abs() - boxes.h[k][b]).max(0.0);
            e(0, x).hypot(e(1, y))
        };
        let (mut offsets, mut order) = (vec![0], Vec::new());
        let half_diagonal = std::f32::consts::FRAC_1_SQRT_2;
        for cy in 0..CELLS {
            for cx in 0..CELLS {
                let (x, y) = (cx as f32 + 0.5 - h, cy as f32 + 0.5 - h);
                let mut near: Vec<(f32, usize)> = (0..n)
                    .map(|b| (if b < 2 { -1.0 } else { gap(b, x, y) }, b))
                    .filter(|&(d, _)| d <= range + half_diagonal + 1e-3)
                    .collect();
                near.sort_by(|a, b| a.0.total_cmp(&b.0));
                order.extend(near.iter().map(|&(_, b)| b as u16));
                offsets.push(order.len());
            }
        }
        Self {
            boxes,
            range,
            offsets,
            order,
            all: (0..n as u16).collect(),
        }
    }

    /// The scene of `wh`'s layout for rays of length `range`, built once per process: every
    /// world of a layout shares it. Built per world, the scenes of `specs/quick.toml`'s 16
    /// worlds were most of the 64 ms `perf` saw in `World::new`, on one thread, before the
    /// first step (BENCHMARKS.md, stop 41).
    pub fn shared(wh: &Warehouse, range: f32) -> Arc<StaticScene> {
        static SCENES: BuiltOnce<(Layout, u32), StaticScene> = Mutex::new(Vec::new());
        built_once(&SCENES, (wh.layout(), range.to_bits()), || {
            StaticScene::new(wh, range)
        })
    }

    /// The boxes to visit from `origin`, nearest first.
    fn boxes_from(&self, origin: [f32; 3]) -> &[u16] {
        let h = HALF_SIZE;
        let (x, y) = (origin[0] + h, origin[1] + h);
        if !(0.0..CELLS as f32).contains(&x) || !(0.0..CELLS as f32).contains(&y) {
            return &self.all;
        }
        let c = (y as usize) * CELLS + x as usize;
        &self.order[self.offsets[c]..self.offsets[c + 1]]
    }
}

/// What a coalition's rays can see besides the static scene.
#[derive(Clone, Copy, Debug)]
pub enum Movable {
    /// A rotation-locked box: centre, half-extents, class.
    Box([f32; 3], [f32; 3], HitClass),
    /// A target's ball: centre, radius.
    Ball([f32; 3], f32),
}

/// Rays processed together: one 256-bit vector of `f32`.
const LANES: usize = 8;
/// One value per lane.
type Lanes = [f32; LANES];

/// One agent's ray directions in structure-of-arrays form, in chunks of [`LANES`] rays
/// (the last one padded with copies of the first ray, whose results are dropped), with
/// `1 / d` per axis.
#[derive(Clone, Debug)]
pub struct RaySet {
    n: usize,
    d: Vec<[Lanes; 3]>,
    denom: Vec<[Lanes; 3]>,
}

impl RaySet {
    /// The rays along `dirs` (unit vectors).
    pub fn new(dirs: &[Vector]) -> Self {
        let chunks = dirs.len().div_ceil(LANES);
        let (mut d, mut denom) = (
            vec![[[0.0; LANES]; 3]; chunks],
            vec![[[0.0; LANES]; 3]; chunks],
        );
        for j in 0..chunks * LANES {
            let v = dirs.get(j).or(dirs.first()).copied().unwrap_or(Vector::X);
            for k in 0..3 {
                d[j / LANES][k][j % LANES] = v[k];
                denom[j / LANES][k][j % LANES] = 1.0 / v[k];
            }
        }
        Self {
            n: dirs.len(),
            d,
            denom,
        }
    }
}

/// The distance from the origin to a box (`lo` = origin − centre, half-extents `h`), less a
/// millimetre of slack so that rounding never culls a hit.
#[inline(always)]
fn distance_to(lo: [f32; 3], h: [f32; 3]) -> f32 {
    let mut d2 = 0.0;
    for k in 0..3 {
        let e = (lo[k].abs() - h[k]).max(0.0);
        d2 += e * e;
    }
    d2.sqrt() - 1e-3
}

/// The current first hits of one chunk of rays.
#[derive(Clone, Copy)]
struct Best {
    t: Lanes,
    class: [u8; LANES],
    /// The farthest of `t`: a box farther away than this cannot change the chunk.
    reach: f32,
}

impl Best {
    #[inline(always)]
    fn update(&mut self, t: &Lanes, class: u8) {
        for ((best, c), &t) in self.t.iter_mut().zip(&mut self.class).zip(t) {
            if t < *best {
                *best = t;
                *c = class;
            }
        }
        self.reach = self.t.iter().fold(0.0, |m: f32, &x| m.max(x));
    }
}

/// Parry's solid ray–AABB test (`Aabb::cast_local_ray`) of one chunk of rays against one
/// box, in the box's frame (`lo` = origin − centre); ∞ where a ray misses. The comparisons
/// are written out instead of `f32::max`/`min` (fewer instructions per lane); they pick the
/// same values, a NaN `near` or `far` included.
#[inline(always)]
fn box_hits(den: &[Lanes; 3], lo: [f32; 3], h: [f32; 3], range: f32) -> Lanes {
    let below = [0, 1, 2].map(|k| -h[k] - lo[k]);
    let above = [0, 1, 2].map(|k| h[k] - lo[k]);
    let mut out = [0.0; LANES];
    for i in 0..LANES {
        let (mut tmin, mut tmax) = (0.0f32, range);
        for k in 0..3 {
            let near = below[k] * den[k][i];
            let far = above[k] * den[k][i];
            let (near, far) = if near > far { (far, near) } else { (near, far) };
            tmin = if near > tmin { near } else { tmin };
            tmax = if far < tmax { far } else { tmax };
        }
        out[i] = if tmin <= tmax { tmin } else { f32::INFINITY };
    }
    out
}

/// Parry's solid ray–ball test (`ray_toi_with_ball`) of one chunk of rays against one ball
/// (`dc` = origin − centre); ∞ where a ray misses or hits beyond `range`.
#[inline(always)]
fn ball_hits(d: &[Lanes; 3], dc: [f32; 3], radius: f32, range: f32) -> Lanes {
    let c = dc[0] * dc[0] + dc[1] * dc[1] + dc[2] * dc[2] - radius * radius;
    let mut out = [0.0; LANES];
    for i in 0..LANES {
        let (x, y, z) = (d[0][i], d[1][i], d[2][i]);
        let a = x * x + y * y + z * z;
        let b = dc[0] * x + dc[1] * y + dc[2] * z;
        let t = if a == 0.0 {
            if c > 0.0 { f32::INFINITY } else { 0.0 }
        } else if c > 0.0 && b > 0.0 {
            f32::INFINITY
        } else {
            let delta = b * b - a * c;
            if delta < 0.0 {
                f32::INFINITY
            } else {
                let t = (-b - delta.sqrt()) / a;
                if t <= 0.0 { 0.0 } else { t }
            }
        };
        out[i] = if t <= range { t } else { f32::INFINITY };
    }
    out
}

/// No hit yet.
const NONE: u8 = u8::MAX;

#[inline(always)]
fn k_cast(
    (scene, movables, skip, origin, rays, range, best): (
        &StaticScene,
        &[Movable],
        usize,
        [f32; 3],
        &RaySet,
        f32,
        &mut [Best],
    ),
) {
    let s = &scene.boxes;
    let obstacle = HitClass::Obstacle as u8;
    let visit = if range <= scene.range {
        scene.boxes_from(origin)
    } else {
        &scene.all
    };
    for &b in visit {
        let b = usize::from(b);
        let lo = [0, 1, 2].map(|k| origin[k] - s.c[k][b]);
        let h = [0, 1, 2].map(|k| s.h[k][b]);
        let dist = distance_to(lo, h);
        for (den, best) in rays.denom.iter().zip(best.iter_mut()) {
            if dist <= best.reach {
                best.update(&box_hits(den, lo, h, range), obstacle);
            }
        }
    }
    for (k, m) in movables.iter().enumerate() {
        if k == skip {
            continue;
        }
        match *m {
            Movable::Box(c, h, class) => {
                let lo = [0, 1, 2].map(|k| origin[k] - c[k]);
                let dist = distance_to(lo, h);
                for (den, best) in rays.denom.iter().zip(best.iter_mut()) {
                    if dist <= best.reach {
                        best.update(&box_hits(den, lo, h, range), class as u8);
                    }
                }
            }
            Movable::Ball(c, radius) => {
                let dc = [0, 1, 2].map(|k| origin[k] - c[k]);
                let dist = distance_to(dc, [radius; 3]);
                for (d, best) in rays.d.iter().zip(best.iter_mut()) {
                    if dist <= best.reach {
                        best.update(&ball_hits(d, dc, radius, range), HitClass::Target as u8);
                    }
                }
            }
        }
    }
}

/// The first hit of each ray of `rays` from `origin` within `range`: the static scene, then
/// `movables` except number `skip` (the casting body). `out` receives each ray's
/// (distance, class) or `None`, in ray order.
pub fn cast(
    scene: &StaticScene,
    movables: &[Movable],
    skip: usize,
    origin: Vector,
    rays: &RaySet,
    range: f32,
    mut out: impl FnMut(Option<(f32, HitClass)>),
) {
    let none = Best {
        t: [f32::INFINITY; LANES],
        class: [NONE; LANES],
        reach: f32::INFINITY,
    };
    let mut best = vec![none; rays.d.len()];
    let o = [origin.x, origin.y, origin.z];
    crate::simd::dispatch(
        k_cast,
        (scene, movables, skip, o, rays, range, &mut best[..]),
    );
    let hits = best.iter().flat_map(|b| b.t.iter().zip(&b.class));
    for (&t, &c) in hits.take(rays.n) {
        out(HitClass::from_index(c).map(|class| (t, class)));
    }
}
