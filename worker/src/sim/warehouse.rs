//! Warehouse geometry (paper §IV-A-1, Figs. 3 and 13): walls, the cross with doorways, rack
//! rows, aisle obstacles, rack faces for targets, spawn slots and the demonstrator's waypoints.
//!
//! Pure geometry, no physics: `world/` turns the boxes into rapier colliders and
//! `render.rs` draws them. Units are metres, z up, the floor is x, y ∈ [−25, 25].
//!
//! Each sub-zone is laid out in *zone-local* coordinates (u, v) ∈ [0, 25]², measured from
//! the centre of the cross, and mirrored into the four quadrants (x = sx·u, y = sy·v), so all
//! four zones are identical up to reflection:
//! - the cross walls are at u = 0 and v = 0; the doorways (4 m wide) are at
//!   u = 0, v ∈ [10.5, 14.5] and v = 0, u ∈ [10.5, 14.5];
//! - three rack rows, 1 m deep, 6 m tall, run along u ∈ [4.5, 20] at v ∈ [5, 6], [12, 13],
//!   [19, 20], leaving a cross aisle (u < 4.5) next to the cross wall and four long aisles.

use std::sync::{Arc, Mutex};

use super::config::Layout;

/// Half the floor side, m.
pub const HALF_SIZE: f32 = 25.0;
/// Ceiling height, m.
pub const CEILING: f32 = 7.0;
/// Thickness of the cross walls, m.
pub const CROSS_WALL_THICKNESS: f32 = 0.4;
/// Doorway width, m.
pub const DOOR_WIDTH: f32 = 4.0;
/// Distance of each doorway's centre from the centre of the cross, m.
pub const DOOR_OFFSET: f32 = 12.5;
/// Rack height, m.
pub const RACK_HEIGHT: f32 = 6.0;

const RACK_U: (f32, f32) = (4.5, 20.0);
const RACK_V: [(f32, f32); 3] = [(5.0, 6.0), (12.0, 13.0), (19.0, 20.0)];
/// Aisle centre lines (zone-local v) — between the cross wall, the racks and the outer wall.
pub const AISLE_V: [f32; 4] = [2.6, 9.0, 16.0, 22.4];
/// Centre line of the cross aisle next to the cross wall (zone-local u).
pub const CROSS_AISLE_U: f32 = 2.3;

/// What a static box is; rays report all of them as "obstacle".
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObstacleKind {
    /// Boundary or cross wall, full height.
    Wall,
    /// Rack row.
    Rack,
    /// Pillar (complex layout), full height.
    Pillar,
    /// Pallet (complex layout), low.
    Pallet,
}

/// An axis-aligned static box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StaticBox {
    /// Minimum corner, m.
    pub min: [f32; 3],
    /// Maximum corner, m.
    pub max: [f32; 3],
    /// What it is.
    pub kind: ObstacleKind,
}

impl StaticBox {
    fn new(min: [f32; 3], max: [f32; 3], kind: ObstacleKind) -> Self {
        Self { min, max, kind }
    }

    /// Centre, m.
    pub fn center(&self) -> [f32; 3] {
        [0, 1, 2].map(|i| 0.5 * (self.min[i] + self.max[i]))
    }

    /// Half-extents, m.
    pub fn half_extents(&self) -> [f32; 3] {
        [0, 1, 2].map(|i| 0.5 * (self.max[i] - self.min[i]))
    }

    /// Whether the point (x, y) lies inside the box's footprint grown by `margin`.
    pub fn contains_xy(&self, x: f32, y: f32, margin: f32) -> bool {
        x >= self.min[0] - margin
            && x <= self.max[0] + margin
            && y >= self.min[1] - margin
            && y <= self.max[1] + margin
    }
}

/// The long vertical face of a rack row, where targets sit. Faces are parallel to x.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RackFace {
    /// Sub-zone index (see [`zone_of`]).
    pub zone: usize,
    /// y of the face plane, m.
    pub y: f32,
    /// Extent along x, m (x0 < x1).
    pub x0: f32,
    /// Extent along x, m.
    pub x1: f32,
    /// Outward normal's y component, ±1.
    pub normal_y: f32,
    /// Centre line (y) of the aisle the face looks onto, m.
    pub aisle_y: f32,
}

/// Sub-zone signs (sx, sy) by index: 0 = (+, +), 1 = (−, +), 2 = (−, −), 3 = (+, −).
pub const ZONE_SIGNS: [(f32, f32); 4] = [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)];

/// Sub-zone index of a point (ties on the cross go to the positive side).
pub fn zone_of(x: f32, y: f32) -> usize {
    match (x >= 0.0, y >= 0.0) {
        (true, true) => 0,
        (false, true) => 1,
        (false, false) => 2,
        (true, false) => 3,
    }
}

/// A doorway in the cross: its centre and the two zones it joins.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Doorway {
    /// Centre on the floor, m.
    pub center: [f32; 2],
    /// The two sub-zones it connects.
    pub zones: (usize, usize),
    /// Whether the doorway is in the wall x = 0 (else in the wall y = 0).
    pub in_x_wall: bool,
}

/// The four doorways: north (x = 0, y = 12.5) joins zones 0–1, west 1–2, south 2–3, east 3–0.
pub const DOORWAYS: [Doorway; 4] = [
    Doorway {
        center: [0.0, DOOR_OFFSET],
        zones: (0, 1),
        in_x_wall: true,
    },
    Doorway {
        center: [-DOOR_OFFSET, 0.0],
        zones: (1, 2),
        in_x_wall: false,
    },
    Doorway {
        center: [0.0, -DOOR_OFFSET],
        zones: (2, 3),
        in_x_wall: true,
    },
    Doorway {
        center: [DOOR_OFFSET, 0.0],
        zones: (3, 0),
        in_x_wall: false,
    },
];

/// The static scene of one layout.
#[derive(Clone, Debug)]
pub struct Warehouse {
    layout: Layout,
    boxes: Vec<StaticBox>,
    faces: Vec<RackFace>,
    spawns: Vec<[f32; 2]>,
}

/// Zone-local obstacles of the complex layout: (u, v, half_u, half_v, height, kind). Placed
/// beside the aisle centre lines (≥ 1 m off them) so the aisles stay passable, as in Fig. 13.
const COMPLEX_OBSTACLES: [(f32, f32, f32, f32, f32, ObstacleKind); 9] = [
    (3.9, 8.0, 0.3, 0.3, CEILING, ObstacleKind::Pillar),
    (3.9, 17.5, 0.3, 0.3, CEILING, ObstacleKind::Pillar),
    (10.0, 10.6, 0.3, 0.3, CEILING, ObstacleKind::Pillar),
    (15.0, 7.5, 0.3, 0.3, CEILING, ObstacleKind::Pillar),
    (8.0, 17.5, 0.3, 0.3, CEILING, ObstacleKind::Pillar),
    (9.0, 1.0, 0.6, 0.6, 1.2, ObstacleKind::Pallet),
    (16.5, 4.2, 0.6, 0.6, 1.2, ObstacleKind::Pallet),
    (12.0, 23.9, 0.6, 0.6, 1.2, ObstacleKind::Pallet),
    (23.6, 9.0, 0.6, 0.6, 1.2, ObstacleKind::Pallet),
];

/// A process-wide cache of things built from a layout: `(key, value)` entries.
pub(crate) type BuiltOnce<K, T> = Mutex<Vec<(K, Arc<T>)>>;

/// The entry for `key` in a process-wide `cache` of things built from a layout (the floor
/// grid, the ray scene), built by `build` the first time — under the lock, so only once.
pub(crate) fn built_once<K: PartialEq, T>(
    cache: &BuiltOnce<K, T>,
    key: K,
    build: impl FnOnce() -> T,
) -> Arc<T> {
    let mut entries = cache.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, v)) = entries.iter().find(|(k, _)| *k == key) {
        return v.clone();
    }
    let v = Arc::new(build());
    entries.push((key, v.clone()));
    v
}

impl Warehouse {
    /// Builds the geometry of `layout`.
    pub fn new(layout: Layout) -> Self {
        let mut boxes = Vec::new();
        let h = HALF_SIZE;
        let t = 0.5; // boundary wall thickness, outside the floor
        let w = ObstacleKind::Wall;
        boxes.push(StaticBox::new(
            [-h - t, -h - t, 0.0],
            [h + t, -h, CEILING],
            w,
        ));
        boxes.push(StaticBox::new([-h - t, h, 0.0], [h + t, h + t, CEILING], w));
        boxes.push(StaticBox::new([-h - t, -h, 0.0], [-h, h, CEILING], w));
        boxes.push(StaticBox::new([h, -h, 0.0], [h + t, h, CEILING], w));
        // The cross: each wall is cut by two doorways, at ±DOOR_OFFSET.
        let ct = CROSS_WALL_THICKNESS / 2.0;
        let d0 = DOOR_OFFSET - DOOR_WIDTH / 2.0;
        let d1 = DOOR_OFFSET + DOOR_WIDTH / 2.0;
        for (a, b) in [(-h, -d1), (-d0, d0), (d1, h)] {
            boxes.push(StaticBox::new([-ct, a, 0.0], [ct, b, CEILING], w));
        }
        // The y = 0 wall is split at the x = 0 wall so the two do not overlap.
        for (a, b) in [(-h, -d1), (-d0, -ct), (ct, d0), (d1, h)] {
            boxes.push(StaticBox::new([a, -ct, 0.0], [b, ct, CEILING], w));
        }
        let mut faces = Vec::new();
        for (zone, &(sx, sy)) in ZONE_SIGNS.iter().enumerate() {
            for (row, &(v0, v1)) in RACK_V.iter().enumerate() {
                boxes.push(mirrored(
                    sx,
                    sy,
                    RACK_U,
                    (v0, v1),
                    RACK_HEIGHT,
                    ObstacleKind::Rack,
                ));
                let (x0, x1) = sorted(sx * RACK_U.0, sx * RACK_U.1);
                // The face at v0 looks onto aisle `row`, the face at v1 onto aisle `row + 1`.
                faces.push(RackFace {
                    zone,
                    y: sy * v0,
                    x0,
                    x1,
                    normal_y: -sy,
                    aisle_y: sy * AISLE_V[row],
                });
                faces.push(RackFace {
                    zone,
                    y: sy * v1,
                    x0,
                    x1,
                    normal_y: sy,
                    aisle_y: sy * AISLE_V[row + 1],
                });
            }
            if layout == Layout::Complex {
                for &(u, v, hu, hv, height, kind) in &COMPLEX_OBSTACLES {
                    boxes.push(mirrored(
                        sx,
                        sy,
                        (u - hu, u + hu),
                        (v - hv, v + hv),
                        height,
                        kind,
                    ));
                }
            }
        }
        // Spawn slots: on the aisle centre lines, clear of every box by 1 m.
        let mut spawns = Vec::new();
        for &(sx, sy) in &ZONE_SIGNS {
            for &v in &AISLE_V {
                for u in [7.0, 11.0, 15.0, 19.0] {
                    let (x, y) = (sx * u, sy * v);
                    if !boxes.iter().any(|b| b.contains_xy(x, y, 1.0)) {
                        spawns.push([x, y]);
                    }
                }
            }
        }
        Self {
            layout,
            boxes,
            faces,
            spawns,
        }
    }

    /// The layout this geometry is for.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// Every static box (walls, racks, obstacles). The floor and ceiling are not included.
    pub fn boxes(&self) -> &[StaticBox] {
        &self.boxes
    }

    /// Rack faces, where targets are placed.
    pub fn faces(&self) -> &[RackFace] {
        &self.faces
    }

    /// Spawn slots (x, y) for UGVs, m.
    pub fn spawns(&self) -> &[[f32; 2]] {
        &self.spawns
    }

    /// Whether the floor point (x, y) is free for a body of half-size `margin`.
    pub fn is_free(&self, x: f32, y: f32, margin: f32) -> bool {
        x.abs() < HALF_SIZE - margin
            && y.abs() < HALF_SIZE - margin
            && !self.boxes.iter().any(|b| b.contains_xy(x, y, margin))
    }

    /// Whether the straight floor segment a → b keeps `margin` clear of every box (sampled
    /// every 0.1 m).
    pub fn segment_clear(&self, a: [f32; 2], b: [f32; 2], margin: f32) -> bool {
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let n = (len / 0.1).ceil().max(1.0) as usize;
        (0..=n).all(|i| {
            let t = i as f32 / n as f32;
            self.is_free(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), margin)
        })
    }
}

fn sorted(a: f32, b: f32) -> (f32, f32) {
    if a <= b { (a, b) } else { (b, a) }
}

/// A zone-local box mirrored into the quadrant (sx, sy).
fn mirrored(
    sx: f32,
    sy: f32,
    u: (f32, f32),
    v: (f32, f32),
    height: f32,
    kind: ObstacleKind,
) -> StaticBox {
    let (x0, x1) = sorted(sx * u.0, sx * u.1);
    let (y0, y1) = sorted(sy * v.0, sy * v.1);
    StaticBox::new([x0, y0, 0.0], [x1, y1, height], kind)
}
