//! The sensors' ray casts without rapier's query pipeline: every collider a ray can see is an
//! axis-aligned box (walls, racks, pillars, pallets, floor, ceiling, and the agents, whose
//! rotations are locked) or a ball (targets), so a scan of the few dozen boxes within range
//! beats a BVH walk per ray: the static boxes [`LANES`] at a time against one ray, nearest
//! first, until they are farther than its hit; the movables against [`LANES`] rays at a time.
//!
//! Each test is parry's own arithmetic (the box's local frame, `1 / d` per axis, the same
//! min/max order), so the distances equal rapier's bit for bit. A zero direction component
//! gives an infinite `1 / d`; with `f32::max`/`min` ignoring the NaN of `0 · ∞`, that is
//! exactly parry's separate "origin inside the slab" test.

use std::sync::{Arc, Mutex};

use super::config::Layout;
use super::obs::HitClass;
use super::warehouse::{BuiltOnce, CEILING, HALF_SIZE, Warehouse, built_once};
use crate::simd::{self, Kernel};
use rapier3d::prelude::Vector;

/// Rays processed together, and static boxes tested together against one ray: one 256-bit
/// vector of `f32`.
const LANES: usize = 8;
/// One value per lane.
type Lanes = [f32; LANES];

/// [`LANES`] static boxes as centres and half-extents, one vector per coordinate, with how
/// near to the origin the nearest of them can be.
#[derive(Clone, Copy, Debug)]
struct BoxGroup {
    c: [Lanes; 3],
    h: [Lanes; 3],
    /// No box of this group (or of any later group in its list) is nearer than this to an
    /// origin in the list's cell: a ray that already hit something nearer stops its scan.
    near: f32,
}

/// A padding lane's box, far outside the warehouse: every ray misses it.
const NOWHERE: ([f32; 3], [f32; 3]) = ([1e9; 3], [0.0; 3]);

/// `(centre, half-extents, nearness)` of boxes sorted by nearness, in groups of [`LANES`].
fn groups(boxes: impl Iterator<Item = ([f32; 3], [f32; 3], f32)>) -> Vec<BoxGroup> {
    let boxes: Vec<_> = boxes.collect();
    boxes
        .chunks(LANES)
        .map(|chunk| {
            let mut g = BoxGroup {
                c: [[NOWHERE.0[0]; LANES]; 3],
                h: [[NOWHERE.1[0]; LANES]; 3],
                near: chunk[0].2,
            };
            for (lane, &(c, h, _)) in chunk.iter().enumerate() {
                for k in 0..3 {
                    g.c[k][lane] = c[k];
                    g.h[k][lane] = h[k];
                }
            }
            g
        })
        .collect()
}

/// The static part of a warehouse's ray scene: its boxes, the floor and the ceiling, with
/// the same centres and half-extents as their rapier colliders (`World::reset`).
///
/// Each ray visits the boxes nearest first, [`LANES`] at a time, and stops at the first group
/// farther away than what it already hit: per 1 m floor cell, the boxes within range of some
/// point of the cell, floor and ceiling first (they end most inclined rays), the others by
/// their distance from the cell's centre. (Scanning all of an agent's rays against one box at
/// a time instead, as the scan did before stop 43, cannot stop early: a ring of rays spans
/// every direction, and one of them nearly always sees far.)
#[derive(Clone, Debug)]
pub struct StaticScene {
    range: f32,
    /// `cells[offsets[c]..offsets[c + 1]]`: cell `c`'s boxes.
    offsets: Vec<usize>,
    cells: Vec<BoxGroup>,
    /// Every box, unsorted, for an origin off the floor grid or a longer range.
    all: Vec<BoxGroup>,
}

/// Floor cells per side (1 m cells).
const CELLS: usize = 2 * HALF_SIZE as usize;

impl StaticScene {
    /// The scene of `wh` for rays of length `range`.
    pub fn new(wh: &Warehouse, range: f32) -> Self {
        let h = HALF_SIZE;
        let mut boxes = vec![([0.0, 0.0, -0.5], [h, h, 0.5])];
        boxes.push(([0.0, 0.0, CEILING + 0.5], [h, h, 0.5]));
        boxes.extend(wh.boxes().iter().map(|b| (b.center(), b.half_extents())));
        // Horizontal distance from the point (x, y) to a box's footprint.
        let gap = |(c, h): ([f32; 3], [f32; 3]), x: f32, y: f32| {
            let e = |k: usize, p: f32| ((p - c[k]).abs() - h[k]).max(0.0);
            e(0, x).hypot(e(1, y))
        };
        // An origin in a cell is within half its diagonal of the centre; the millimetre keeps
        // rounding from stopping a scan before a box it would hit.
        let slack = std::f32::consts::FRAC_1_SQRT_2 + 1e-3;
        let (mut offsets, mut cells) = (vec![0], Vec::new());
        for cy in 0..CELLS {
            for cx in 0..CELLS {
                let (x, y) = (cx as f32 + 0.5 - h, cy as f32 + 0.5 - h);
                let mut near: Vec<_> = boxes
                    .iter()
                    .enumerate()
                    .map(|(i, &b)| (b.0, b.1, if i < 2 { -1.0 } else { gap(b, x, y) }))
                    .filter(|&(_, _, d)| d <= range + slack)
                    .collect();
                near.sort_by(|a, b| a.2.total_cmp(&b.2));
                cells.extend(groups(near.into_iter().map(|(c, h, d)| (c, h, d - slack))));
                offsets.push(cells.len());
            }
        }
        Self {
            range,
            offsets,
            cells,
            all: groups(boxes.into_iter().map(|(c, h)| (c, h, f32::NEG_INFINITY))),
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

    /// The boxes to visit from `origin` with rays of length `range`, nearest first where the
    /// cell lists apply.
    fn boxes_from(&self, origin: [f32; 3], range: f32) -> &[BoxGroup] {
        let h = HALF_SIZE;
        let (x, y) = (origin[0] + h, origin[1] + h);
        let on_grid = (0.0..CELLS as f32).contains(&x) && (0.0..CELLS as f32).contains(&y);
        if !on_grid || range > self.range {
            return &self.all;
        }
        let c = (y as usize) * CELLS + x as usize;
        &self.cells[self.offsets[c]..self.offsets[c + 1]]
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

/// One axis of parry's solid ray–AABB test (`Aabb::cast_local_ray`): the ray's interval
/// `(tmin, tmax)` inside the box narrowed by this axis' slab, entered and left at `near` and
/// `far` (either order). The comparisons are written out instead of `f32::max`/`min` (fewer
/// instructions per lane); they pick the same values, a NaN `near` or `far` included.
#[inline(always)]
fn narrow((tmin, tmax): (f32, f32), near: f32, far: f32) -> (f32, f32) {
    let (near, far) = if near > far { (far, near) } else { (near, far) };
    let tmin = if near > tmin { near } else { tmin };
    (tmin, if far < tmax { far } else { tmax })
}

/// The hit distance of a narrowed interval: its entry, ∞ where it is empty.
#[inline(always)]
fn entry((tmin, tmax): (f32, f32)) -> f32 {
    if tmin <= tmax { tmin } else { f32::INFINITY }
}

/// Parry's ray–AABB test of one chunk of rays against one box, in the box's frame (`lo` =
/// origin − centre); ∞ where a ray misses.
#[inline(always)]
fn box_hits(den: &[Lanes; 3], lo: [f32; 3], h: [f32; 3], range: f32) -> Lanes {
    let below = [0, 1, 2].map(|k| -h[k] - lo[k]);
    let above = [0, 1, 2].map(|k| h[k] - lo[k]);
    let mut out = [0.0; LANES];
    for i in 0..LANES {
        let mut t = (0.0f32, range);
        for k in 0..3 {
            t = narrow(t, below[k] * den[k][i], above[k] * den[k][i]);
        }
        out[i] = entry(t);
    }
    out
}

/// [`box_hits`] the other way round: one ray (`den` = `1 / d` per axis) from `origin` against
/// a group of boxes, the same arithmetic per box; the nearest hit, ∞ where the ray misses all.
#[inline(always)]
fn nearest_in_group(g: &BoxGroup, origin: [f32; 3], den: [f32; 3], range: f32) -> f32 {
    let mut t = [(0.0f32, range); LANES];
    for k in 0..3 {
        for (i, t) in t.iter_mut().enumerate() {
            let lo = origin[k] - g.c[k][i];
            *t = narrow(*t, (-g.h[k][i] - lo) * den[k], (g.h[k][i] - lo) * den[k]);
        }
    }
    t.iter().fold(f32::INFINITY, |m, &t| {
        let t = entry(t);
        if t < m { t } else { m }
    })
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

/// The scan's operands: the static scene, the movables, the casting body's index among them,
/// the origin, the rays, their range and their first hits so far.
type CastArgs<'a> = (
    &'a StaticScene,
    &'a [Movable],
    usize,
    [f32; 3],
    &'a RaySet,
    f32,
    &'a mut [Best],
);

/// Every ray's first hit: the static scene ray by ray, then the movables chunk by chunk.
struct KCast;

impl<'a> Kernel<CastArgs<'a>> for KCast {
    type Output = ();

    #[inline(always)]
    fn run((scene, movables, skip, origin, rays, range, best): CastArgs<'a>) {
        let obstacle = HitClass::Obstacle as u8;
        let visit = scene.boxes_from(origin, range);
        for (den, best) in rays.denom.iter().zip(best.iter_mut()) {
            let mut t = [f32::INFINITY; LANES];
            for (i, t) in t.iter_mut().enumerate() {
                let den = [den[0][i], den[1][i], den[2][i]];
                for g in visit {
                    if g.near > *t {
                        break;
                    }
                    let hit = nearest_in_group(g, origin, den, range);
                    *t = if hit < *t { hit } else { *t };
                }
            }
            best.update(&t, obstacle);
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
    // An agent's rays fit in a few chunks (8 and 24 rays by default): no allocation then.
    let (mut few, mut many) = ([none; 4], Vec::new());
    let best = if rays.d.len() <= few.len() {
        &mut few[..rays.d.len()]
    } else {
        many.resize(rays.d.len(), none);
        &mut many[..]
    };
    let o = [origin.x, origin.y, origin.z];
    simd::dispatch(KCast, (scene, movables, skip, o, rays, range, &mut *best));
    let hits = best.iter().flat_map(|b| b.t.iter().zip(&b.class));
    for (&t, &c) in hits.take(rays.n) {
        out(HitClass::from_index(c).map(|class| (t, class)));
    }
}
