//! The demonstrator's fixed waypoint graph: aisle centre lines, the cross aisle beside the
//! cross wall, and straight crossings through the four doorways. Routes are found by
//! breadth-first search (fewest waypoints, not shortest distance): a plain, repeatable
//! route, deliberately not optimised (paper §IV-A-3).

use crate::sim::warehouse::{AISLE_V, CROSS_AISLE_U, DOOR_OFFSET, ZONE_SIGNS, zone_of};
use std::collections::VecDeque;

/// Zone-local (u, v) of the graph nodes of one zone: the cross-aisle node of each aisle,
/// the cross-aisle node facing the x-wall doorway, and the aisle-0 node facing the y-wall one.
const LOCAL_NODES: [(f32, f32); 6] = [
    (CROSS_AISLE_U, AISLE_V[0]),
    (CROSS_AISLE_U, AISLE_V[1]),
    (CROSS_AISLE_U, DOOR_OFFSET),
    (CROSS_AISLE_U, AISLE_V[2]),
    (CROSS_AISLE_U, AISLE_V[3]),
    (DOOR_OFFSET, AISLE_V[0]),
];
/// Edges inside a zone (indices into `LOCAL_NODES`).
const LOCAL_EDGES: [(usize, usize); 5] = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 5)];
/// Index of the node facing the doorway in the x = 0 wall.
const X_DOOR_NODE: usize = 2;
/// Index of the node facing the doorway in the y = 0 wall.
const Y_DOOR_NODE: usize = 5;

/// The graph: node positions (world x, y) and adjacency lists.
#[derive(Clone, Debug)]
pub struct RouteGraph {
    nodes: Vec<[f32; 2]>,
    adj: Vec<Vec<usize>>,
}

impl Default for RouteGraph {
    fn default() -> Self {
        Self::new()
    }
}

impl RouteGraph {
    /// The graph of the (simple or complex — they share the aisles) warehouse.
    pub fn new() -> Self {
        let per = LOCAL_NODES.len();
        let mut nodes = Vec::new();
        for &(sx, sy) in &ZONE_SIGNS {
            for &(u, v) in &LOCAL_NODES {
                nodes.push([sx * u, sy * v]);
            }
        }
        let mut adj = vec![Vec::new(); nodes.len()];
        let mut link = |a: usize, b: usize| {
            adj[a].push(b);
            adj[b].push(a);
        };
        for z in 0..4 {
            for &(a, b) in &LOCAL_EDGES {
                link(z * per + a, z * per + b);
            }
        }
        // Doorways: zones 0–1 and 2–3 share the x = 0 wall, zones 1–2 and 3–0 the y = 0 wall.
        link(X_DOOR_NODE, per + X_DOOR_NODE);
        link(2 * per + X_DOOR_NODE, 3 * per + X_DOOR_NODE);
        link(per + Y_DOOR_NODE, 2 * per + Y_DOOR_NODE);
        link(3 * per + Y_DOOR_NODE, Y_DOOR_NODE);
        Self { nodes, adj }
    }

    /// Node positions, m.
    pub fn nodes(&self) -> &[[f32; 2]] {
        &self.nodes
    }

    /// The cross-aisle node of aisle `aisle` in the zone of (x, y).
    pub fn aisle_node(&self, x: f32, y: f32, aisle: usize) -> usize {
        let z = zone_of(x, y);
        let local = match aisle {
            0 => 0,
            1 => 1,
            2 => 3,
            _ => 4,
        };
        z * LOCAL_NODES.len() + local
    }

    /// Breadth-first route from node `a` to node `b` (inclusive), as positions.
    pub fn route(&self, a: usize, b: usize) -> Vec<[f32; 2]> {
        let mut prev = vec![usize::MAX; self.nodes.len()];
        let mut q = VecDeque::from([a]);
        prev[a] = a;
        while let Some(n) = q.pop_front() {
            if n == b {
                break;
            }
            for &m in &self.adj[n] {
                if prev[m] == usize::MAX {
                    prev[m] = n;
                    q.push_back(m);
                }
            }
        }
        let mut path = vec![self.nodes[b]];
        let mut n = b;
        while n != a && prev[n] != usize::MAX {
            n = prev[n];
            path.push(self.nodes[n]);
        }
        path.reverse();
        path
    }
}

/// Index of the aisle whose centre line is nearest to y (zone-local |y|).
pub fn nearest_aisle(y: f32) -> usize {
    let v = y.abs();
    let mut best = 0;
    for (i, a) in AISLE_V.iter().enumerate() {
        if (a - v).abs() < (AISLE_V[best] - v).abs() {
            best = i;
        }
    }
    best
}

/// World y of aisle `aisle`'s centre line in the zone containing y.
pub fn aisle_y(y: f32, aisle: usize) -> f32 {
    let sy = if y >= 0.0 { 1.0 } else { -1.0 };
    sy * AISLE_V[aisle]
}
