//! UGV navigation over the warehouse floor: a grid with each cell's clearance from the
//! boxes, and per goal a cost-to-go field (Dijkstra, 8-connected) whose steepest descent is
//! the route. Cells near a box cost more, so routes keep to the middle of aisles and
//! doorways. The demonstrator drives by it; the optional route-hint sensor
//! (`sensors.route_hint`) reports it, as a warehouse robot's map-based planner would.
//!
//! Why a field and not a waypoint plan: the direction to drive is then a function of where
//! the UGV is and where it is going, nothing else. A plan made at the start of a route
//! depends on where the UGV stood then, so from one spot two episodes could drive opposite
//! ways, and a learner imitating it (BC, DAgger labels) sees the same observation with
//! opposite actions (measured: a demonstrator re-planning from scratch disagreed with the
//! one following its plan on 26 % of steps).

use super::episode::Target;
use super::warehouse::{HALF_SIZE, RackFace, Warehouse};
use std::cmp::Ordering;
use std::collections::{BinaryHeap, VecDeque};
use std::sync::{Arc, Mutex};

/// Grid cell side, m.
const CELL: f32 = 0.25;
/// Cells per side.
const N: usize = (2.0 * HALF_SIZE / CELL) as usize;
/// Cells closer than this to a box are not driven through (UGV half-diagonal + margin), m.
const MIN_CLEARANCE: f32 = 0.6;
/// Within this clearance a cell's cost grows linearly, up to `1 + WALL_COST`, m.
const COMFORT_CLEARANCE: f32 = 1.8;
const WALL_COST: f32 = 4.0;
/// How far ahead along the route the UGV steers, cells.
const LOOK_AHEAD: usize = 6;

/// Stand-off of the UGV from a rack face when scanning a low target, m.
pub const LOW_STANDOFF: f32 = 0.75;
/// Stand-off of the UGV from a rack face when launching for a high target, m.
pub const HIGH_STANDOFF: f32 = 1.3;

/// The rack face target `t` sits on, if any.
pub fn face_of(wh: &Warehouse, t: &Target) -> Option<RackFace> {
    wh.faces()
        .iter()
        .find(|f| (f.y - t.pos[1]).abs() < 0.05 && t.pos[0] >= f.x0 - 0.5 && t.pos[0] <= f.x1 + 0.5)
        .copied()
}

/// Where a UGV parks for target `t`: off its rack face, in the aisle (the target's own floor
/// point when it is not on a face).
pub fn stand_point(wh: &Warehouse, t: &Target) -> [f32; 2] {
    match face_of(wh, t) {
        Some(f) => {
            let off = if t.high { HIGH_STANDOFF } else { LOW_STANDOFF };
            [t.pos[0], f.y + f.normal_y * off]
        }
        None => [t.pos[0], t.pos[1]],
    }
}

/// Fields kept per grid: a goal's field is wanted by its world's route hint and by every
/// demonstrator shadowing an agent bound there (DAgger); 64 fields are 10 MB.
const CACHED_FIELDS: usize = 64;

/// Clearance of every floor cell of one warehouse, and the latest cost fields made over it.
#[derive(Debug)]
pub struct NavGrid {
    /// Each cell's distance to the nearest box footprint or outer edge, m (kept for the
    /// tests' reference Dijkstra; the fields need only `step_cost`).
    #[cfg_attr(not(test), allow(dead_code))]
    clearance: Vec<f32>,
    /// Per cell, the cost of the step to each of its 8 neighbours (in [`STEPS`] order):
    /// infinite where the neighbour is off the floor or not free. Made once per grid so that
    /// a Dijkstra does one add per neighbour; the values are the ones it computed per step
    /// before, bit for bit.
    step_cost: Vec<[f32; 8]>,
    /// The latest fields, by goal cell (a field depends on its goal's cell only).
    fields: Mutex<VecDeque<(usize, Arc<[f32]>)>>,
}

/// Cost-to-go to one goal over a [`NavGrid`].
#[derive(Clone, Debug)]
pub struct CostField {
    /// The goal point, m.
    pub goal: [f32; 2],
    cost: Arc<[f32]>,
}

fn index(i: usize, j: usize) -> usize {
    j * N + i
}

/// Centre of cell (i, j), m.
fn centre(i: usize, j: usize) -> [f32; 2] {
    [
        -HALF_SIZE + (i as f32 + 0.5) * CELL,
        -HALF_SIZE + (j as f32 + 0.5) * CELL,
    ]
}

/// The cell holding the point (clamped to the floor).
fn cell_of(p: [f32; 2]) -> (usize, usize) {
    let c = |x: f32| (((x + HALF_SIZE) / CELL).floor().max(0.0) as usize).min(N - 1);
    (c(p[0]), c(p[1]))
}

/// The 8 steps from a cell, `(di, dj, length in cells)`.
const STEPS: [(i32, i32, f32); 8] = [
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, std::f32::consts::SQRT_2),
    (1, -1, std::f32::consts::SQRT_2),
    (-1, 1, std::f32::consts::SQRT_2),
    (-1, -1, std::f32::consts::SQRT_2),
];

/// The 8 neighbours of a cell with their step lengths (in cells).
fn neighbours(i: usize, j: usize) -> impl Iterator<Item = (usize, usize, f32)> {
    STEPS.into_iter().filter_map(move |(di, dj, l)| {
        let (a, b) = (i as i32 + di, j as i32 + dj);
        (a >= 0 && b >= 0 && (a as usize) < N && (b as usize) < N)
            .then_some((a as usize, b as usize, l))
    })
}

/// The cost of crossing a cell with clearance `c` (m), per cell length.
fn crossing_cost(c: f32) -> f32 {
    1.0 + WALL_COST * ((COMFORT_CLEARANCE - c) / COMFORT_CLEARANCE).max(0.0)
}

/// Index offset of each of [`STEPS`] in the row-major grid.
fn step_offset(s: usize) -> isize {
    STEPS[s].1 as isize * N as isize + STEPS[s].0 as isize
}

/// A heap entry: cost so far and cell index (u32 keeps the heap's entries at 8 bytes).
#[derive(PartialEq)]
struct Open(f32, u32);

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0)
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

impl NavGrid {
    /// The grid of `wh`: each cell's distance to the nearest box footprint or outer edge.
    pub fn new(wh: &Warehouse) -> Self {
        let mut clearance = vec![0f32; N * N];
        for j in 0..N {
            for i in 0..N {
                let [x, y] = centre(i, j);
                let edge = (HALF_SIZE - x.abs()).min(HALF_SIZE - y.abs());
                let boxes = wh.boxes().iter().map(|b| {
                    let dx = (b.min[0] - x).max(x - b.max[0]).max(0.0);
                    let dy = (b.min[1] - y).max(y - b.max[1]).max(0.0);
                    (dx * dx + dy * dy).sqrt()
                });
                clearance[index(i, j)] = boxes.fold(edge, f32::min);
            }
        }
        let cell_cost: Vec<f32> = clearance.iter().map(|&c| crossing_cost(c)).collect();
        let mut step_cost = vec![[f32::INFINITY; 8]; N * N];
        for j in 0..N {
            for i in 0..N {
                let k = index(i, j);
                for (s, (di, dj, l)) in STEPS.into_iter().enumerate() {
                    let (a, b) = (i as i32 + di, j as i32 + dj);
                    if a < 0 || b < 0 || a as usize >= N || b as usize >= N {
                        continue;
                    }
                    let m = index(a as usize, b as usize);
                    if clearance[m] >= MIN_CLEARANCE {
                        step_cost[k][s] = l * 0.5 * (cell_cost[k] + cell_cost[m]);
                    }
                }
            }
        }
        Self {
            clearance,
            step_cost,
            fields: Mutex::new(VecDeque::with_capacity(CACHED_FIELDS)),
        }
    }

    /// The grid of `wh`'s layout, built once per process: every world and every
    /// demonstrator (one per agent when labelling for DAgger) shares it.
    pub fn shared(wh: &Warehouse) -> Arc<NavGrid> {
        static GRIDS: super::warehouse::BuiltOnce<super::config::Layout, NavGrid> =
            Mutex::new(Vec::new());
        super::warehouse::built_once(&GRIDS, wh.layout(), || NavGrid::new(wh))
    }

    /// The cost-to-go field to `goal`: the cached one of the goal's cell, else a new one.
    pub fn field(&self, goal: [f32; 2]) -> CostField {
        let (gi, gj) = cell_of(goal);
        let g = index(gi, gj);
        let cached = |fields: &VecDeque<(usize, Arc<[f32]>)>| {
            fields.iter().find(|(k, _)| *k == g).map(|(_, c)| c.clone())
        };
        let lock = || self.fields.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(cost) = cached(&lock()) {
            return CostField { goal, cost };
        }
        // Made outside the lock: every world of the process shares this grid, and a lock held
        // through a Dijkstra made the trainers of one process (the learning tests' seeds,
        // `--threads` worlds) wait for each other's goals. Two callers wanting the same new
        // goal at once may both make it; the first one stored is kept.
        let made: Arc<[f32]> = self.dijkstra(g).into();
        let mut fields = lock();
        let cost = match cached(&fields) {
            Some(c) => c,
            None => {
                if fields.len() == CACHED_FIELDS {
                    fields.pop_front();
                }
                fields.push_back((g, made.clone()));
                made
            }
        };
        CostField { goal, cost }
    }

    /// Cost to go to cell `g` from every cell (Dijkstra over free cells; the start cell is
    /// the goal's even when it is not free, so a goal inside a margin is still reached).
    fn dijkstra(&self, g: usize) -> Vec<f32> {
        let mut cost = vec![f32::INFINITY; N * N];
        let mut open = BinaryHeap::with_capacity(4096);
        cost[g] = 0.0;
        open.push(Open(0.0, g as u32));
        while let Some(Open(c, k)) = open.pop() {
            let k = k as usize;
            if c > cost[k] {
                continue;
            }
            for (s, &w) in self.step_cost[k].iter().enumerate() {
                if w == f32::INFINITY {
                    continue; // off the floor, or not free
                }
                let nc = c + w;
                let m = k.wrapping_add_signed(step_offset(s));
                if nc < cost[m] {
                    cost[m] = nc;
                    open.push(Open(nc, m as u32));
                }
            }
        }
        cost
    }

    /// The point to steer for from `p` towards `field.goal`: `LOOK_AHEAD` cells down the
    /// field's steepest descent (the goal itself once it is that close). From a cell the
    /// field does not reach (inside a box's margin), the nearest reached cell.
    pub fn steer(&self, field: &CostField, p: [f32; 2]) -> [f32; 2] {
        let (mut i, mut j) = cell_of(p);
        if !field.cost[index(i, j)].is_finite() {
            match self.nearest_reached(field, i, j) {
                Some((a, b)) => return centre(a, b),
                None => return field.goal,
            }
        }
        for _ in 0..LOOK_AHEAD {
            if field.cost[index(i, j)] == 0.0 {
                return field.goal;
            }
            let best = neighbours(i, j)
                .map(|(a, b, _)| (a, b, field.cost[index(a, b)]))
                .min_by(|x, y| x.2.total_cmp(&y.2));
            match best {
                Some((a, b, c)) if c < field.cost[index(i, j)] => (i, j) = (a, b),
                _ => return field.goal,
            }
        }
        centre(i, j)
    }

    /// Route length left from `p` to the goal along the field, m (∞ where it does not reach).
    pub fn cost_to_go(&self, field: &CostField, p: [f32; 2]) -> f32 {
        let (i, j) = cell_of(p);
        field.cost[index(i, j)] * CELL
    }

    /// The reached cell nearest to (i, j) within 2 m, ring by ring.
    fn nearest_reached(&self, field: &CostField, i: usize, j: usize) -> Option<(usize, usize)> {
        let r_max = (2.0 / CELL) as i32;
        for r in 1..=r_max {
            let mut best: Option<(usize, usize, f32)> = None;
            for dj in -r..=r {
                for di in -r..=r {
                    if di.abs() != r && dj.abs() != r {
                        continue;
                    }
                    let (a, b) = (i as i32 + di, j as i32 + dj);
                    if a < 0 || b < 0 || a as usize >= N || b as usize >= N {
                        continue;
                    }
                    let c = field.cost[index(a as usize, b as usize)];
                    if c.is_finite() && best.is_none_or(|x| c < x.2) {
                        best = Some((a as usize, b as usize, c));
                    }
                }
            }
            if let Some((a, b, _)) = best {
                return Some((a, b));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::config::Layout;

    /// The Dijkstra as first written, one neighbour's step cost computed as it is visited:
    /// the oracle of the precomputed step costs.
    fn reference_dijkstra(grid: &NavGrid, g: usize) -> Vec<f32> {
        let cell_cost = |k: usize| crossing_cost(grid.clearance[k]);
        let mut cost = vec![f32::INFINITY; N * N];
        let mut open = BinaryHeap::new();
        cost[g] = 0.0;
        open.push(Open(0.0, g as u32));
        while let Some(Open(c, k)) = open.pop() {
            let k = k as usize;
            if c > cost[k] {
                continue;
            }
            for (a, b, l) in neighbours(k % N, k / N) {
                let m = index(a, b);
                if grid.clearance[m] < MIN_CLEARANCE {
                    continue;
                }
                let nc = c + l * 0.5 * (cell_cost(k) + cell_cost(m));
                if nc < cost[m] {
                    cost[m] = nc;
                    open.push(Open(nc, m as u32));
                }
            }
        }
        cost
    }

    #[test]
    fn fields_equal_the_reference_dijkstra_bit_for_bit() {
        for layout in [Layout::Simple, Layout::Complex] {
            let grid = NavGrid::new(&Warehouse::new(layout));
            // Corners, edges, a cell inside a box's margin, and a spread of others.
            let goals = [0, N - 1, N * N - 1, N * (N - 1), index(N / 2, N / 2)]
                .into_iter()
                .chain((0..N * N).step_by(N * N / 23 + 7));
            for g in goals {
                let (got, want) = (grid.dijkstra(g), reference_dijkstra(&grid, g));
                let same = got
                    .iter()
                    .zip(&want)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "{layout:?}, goal cell {g}");
            }
        }
    }

    /// Follows the field from `p` with 0.25 m steps; the points passed.
    fn follow(grid: &NavGrid, f: &CostField, mut p: [f32; 2]) -> Vec<[f32; 2]> {
        let mut out = vec![p];
        for _ in 0..2000 {
            let s = grid.steer(f, p);
            let d = [s[0] - p[0], s[1] - p[1]];
            let n = (d[0] * d[0] + d[1] * d[1]).sqrt();
            if n < 0.05 {
                break;
            }
            let step = n.min(0.25);
            p = [p[0] + d[0] / n * step, p[1] + d[1] / n * step];
            out.push(p);
        }
        out
    }

    #[test]
    fn routes_reach_the_goal_through_a_doorway_without_touching_a_box() {
        let wh = Warehouse::new(Layout::Simple);
        let grid = NavGrid::new(&wh);
        // From zone 3 (x > 0, y < 0) to zone 1 (x < 0, y > 0): two doorways.
        let goal = [-12.0, 16.0];
        let f = grid.field(goal);
        let path = follow(&grid, &f, [18.7, -2.6]);
        let end = *path.last().unwrap();
        assert!(
            (end[0] - goal[0]).abs() < 0.1 && (end[1] - goal[1]).abs() < 0.1,
            "{end:?}"
        );
        for p in &path {
            assert!(
                wh.is_free(p[0], p[1], 0.5),
                "{p:?} is within 0.5 m of a box"
            );
        }
    }

    #[test]
    fn the_steering_direction_depends_only_on_the_position() {
        // Markov: two visits of the same point steer the same way, and every point of a route
        // steers towards the rest of that route, never back.
        let wh = Warehouse::new(Layout::Simple);
        let grid = NavGrid::new(&wh);
        let f = grid.field([12.3, 19.25]);
        let path = follow(&grid, &f, [18.7, -2.6]);
        let mut last = f32::INFINITY;
        for p in &path {
            let c = grid.cost_to_go(&f, *p);
            assert!(c <= last + 1e-3, "cost to go rose to {c} at {p:?}");
            last = c;
        }
        assert!(path.len() > 20);
    }

    #[test]
    fn a_goal_cells_field_is_made_once_and_equals_a_fresh_one() {
        let wh = Warehouse::new(Layout::Simple);
        let grid = NavGrid::new(&wh);
        let a = grid.field([12.3, 19.25]);
        // Another point of the same 0.25 m cell: the same field, not a second Dijkstra.
        let b = grid.field([12.35, 19.3]);
        assert!(Arc::ptr_eq(&a.cost, &b.cost));
        assert_eq!(b.goal, [12.35, 19.3]);
        let fresh = NavGrid::new(&wh).field([12.3, 19.25]);
        assert_eq!(a.cost, fresh.cost);
    }
}
