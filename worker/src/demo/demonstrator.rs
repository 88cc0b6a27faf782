//! The scripted demonstrator that plays the paper's human operator (§IV-A-3): the UGV
//! follows the fixed waypoint graph through the doorways to each target *in the given
//! order*; for a high target it parks below it, the UAV takes off, climbs, scans the target,
//! flies back and docks. Nothing is optimised (no route or order optimisation), on purpose.
//!
//! It reads privileged state (`World::coalition_state`, `World::targets`) like a human
//! watching the scene would, and outputs the coalition's 5-float action.

use super::route::{RouteGraph, aisle_y, nearest_aisle};
use crate::sim::warehouse::{RackFace, Warehouse};
use crate::sim::{CoalitionState, Target, World};

/// Stand-off of the UGV from a rack face when scanning a low target, m.
const LOW_STANDOFF: f32 = 0.75;
/// Stand-off of the UGV from a rack face when launching for a high target, m.
const HIGH_STANDOFF: f32 = 1.3;
/// Stand-off of the hovering UAV from a rack face, m.
const UAV_STANDOFF: f32 = 0.5;
/// UGV cruise speed, m/s, and position gain, 1/s.
const UGV_CRUISE: f32 = 1.8;
const UGV_GAIN: f32 = 1.2;
/// UAV cruise speed, m/s, and position gain, 1/s.
const UAV_CRUISE: f32 = 2.2;
const UAV_GAIN: f32 = 1.5;
/// UAV final descent speed onto the dock, m/s.
const DOCK_DESCENT: f32 = 0.35;
/// a_z while the UAV rides docked: a clear "stay docked". With 0, right beside the take-off
/// threshold (0.5), a policy imitating it launches the UAV on a large share of steps through
/// exploration noise alone, so riding docked for hundreds of steps was never learned.
const DOCKED_A_Z: f32 = -1.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Drive,
    TakeOff,
    Climb,
    Approach,
    Return,
    Descend,
}

/// Scripted controller for one coalition.
#[derive(Clone, Debug)]
pub struct Demonstrator {
    graph: RouteGraph,
    warehouse: Option<Warehouse>,
    /// Target being worked on and the waypoints to its stand point.
    target: Option<usize>,
    waypoints: Vec<[f32; 2]>,
    next_wp: usize,
    phase: Phase,
    /// Targets of the episode being played, to notice a new episode.
    seen_targets: Vec<[f32; 3]>,
}

impl Default for Demonstrator {
    fn default() -> Self {
        Self::new()
    }
}

impl Demonstrator {
    /// A fresh demonstrator (it re-plans at every new episode).
    pub fn new() -> Self {
        Self {
            graph: RouteGraph::new(),
            warehouse: None,
            target: None,
            waypoints: Vec::new(),
            next_wp: 0,
            phase: Phase::Drive,
            seen_targets: Vec::new(),
        }
    }

    /// The action for coalition `c` of `world` now: UGV (a_x, a_y), UAV (a_x, a_y, a_z).
    pub fn act(&mut self, world: &World, c: usize) -> [f32; 5] {
        if self
            .warehouse
            .as_ref()
            .is_none_or(|w| w.layout() != world.warehouse().layout())
        {
            self.warehouse = Some(world.warehouse().clone());
        }
        let st = world.coalition_state(c);
        let targets = world.targets(c);
        let dt = world.config().dt;
        let (g_acc, a_acc) = (world.config().ugv.max_accel, world.config().uav.max_accel);
        let positions: Vec<[f32; 3]> = targets.iter().map(|t| t.pos).collect();
        if st.steps == 0 || positions != self.seen_targets {
            self.seen_targets = positions;
            self.target = None;
            self.phase = Phase::Drive;
        }
        let mut ugv_goal: Option<[f32; 2]> = None;
        let mut uav_cmd = [0.0f32; 3];
        let next = targets.iter().position(|t| !t.reached);
        match self.phase {
            Phase::Drive => {
                let Some(k) = next else {
                    return brake(&st, g_acc, dt);
                };
                if self.target != Some(k) {
                    self.plan(&st, &targets[k]);
                    self.target = Some(k);
                }
                let goal = self.waypoints[self.next_wp];
                let last = self.next_wp + 1 == self.waypoints.len();
                let d = dist2(st.ugv_pos, goal);
                if !last && d < 0.5 {
                    self.next_wp += 1;
                }
                ugv_goal = Some(self.waypoints[self.next_wp]);
                let speed = (st.ugv_vel[0].powi(2) + st.ugv_vel[1].powi(2)).sqrt();
                if last && d < 0.15 && speed < 0.15 && targets[k].high && st.docked {
                    self.phase = Phase::TakeOff;
                }
            }
            Phase::TakeOff => {
                uav_cmd = [0.0, 0.0, 1.0];
                if !st.docked {
                    self.phase = Phase::Climb;
                }
            }
            Phase::Climb | Phase::Approach => {
                let Some(k) = self.target.filter(|&k| !targets[k].reached) else {
                    self.phase = Phase::Return;
                    return self.act(world, c);
                };
                let t = targets[k];
                let normal = self.face_normal(&t);
                let goal = if self.phase == Phase::Climb {
                    [st.uav_pos[0], st.uav_pos[1], t.pos[2]]
                } else {
                    [t.pos[0], t.pos[1] + normal * UAV_STANDOFF, t.pos[2]]
                };
                if self.phase == Phase::Climb && (st.uav_pos[2] - t.pos[2]).abs() < 0.2 {
                    self.phase = Phase::Approach;
                }
                uav_cmd = fly(st.uav_pos, st.uav_vel, goal, UAV_CRUISE, a_acc, dt);
            }
            Phase::Return => {
                let goal = [st.ugv_pos[0], st.ugv_pos[1], st.uav_pos[2]];
                if dist2(st.uav_pos, [goal[0], goal[1]]) < 0.15 {
                    self.phase = Phase::Descend;
                }
                uav_cmd = fly(st.uav_pos, st.uav_vel, goal, UAV_CRUISE, a_acc, dt);
            }
            Phase::Descend => {
                if st.docked {
                    self.phase = Phase::Drive;
                    return self.act(world, c);
                }
                let above = st.uav_pos[2] - st.ugv_pos[2];
                let goal = [st.ugv_pos[0], st.ugv_pos[1], st.ugv_pos[2] + 0.2];
                uav_cmd = fly(st.uav_pos, st.uav_vel, goal, UAV_CRUISE, a_acc, dt);
                if above < 1.0 {
                    // Final approach: a slow, steady descent so that the dock catches it.
                    let vz = -DOCK_DESCENT;
                    uav_cmd[2] = ((vz - st.uav_vel[2]) / (a_acc * dt)).clamp(-1.0, -0.01);
                }
            }
        }
        let ugv = match ugv_goal {
            Some(g) => {
                let last = self.next_wp + 1 == self.waypoints.len();
                drive(&st, g, last, g_acc, dt)
            }
            None => {
                let b = brake(&st, g_acc, dt);
                [b[0], b[1]]
            }
        };
        if st.docked && self.phase != Phase::TakeOff {
            uav_cmd[2] = DOCKED_A_Z;
        }
        [ugv[0], ugv[1], uav_cmd[0], uav_cmd[1], uav_cmd[2]]
    }

    /// Outward normal (y) of the rack face a target sits on; 0 when it is not on a face.
    fn face_normal(&self, t: &Target) -> f32 {
        self.face_of(t).map_or(0.0, |f| f.normal_y)
    }

    fn face_of(&self, t: &Target) -> Option<RackFace> {
        self.warehouse.as_ref().and_then(|w| {
            w.faces()
                .iter()
                .find(|f| {
                    (f.y - t.pos[1]).abs() < 0.05
                        && t.pos[0] >= f.x0 - 0.5
                        && t.pos[0] <= f.x1 + 0.5
                })
                .copied()
        })
    }

    /// Waypoints from the UGV's position to the stand point of target `t`.
    fn plan(&mut self, st: &CoalitionState, t: &Target) {
        let (px, py) = (st.ugv_pos[0], st.ugv_pos[1]);
        let (stand, goal_aisle_y) = match self.face_of(t) {
            Some(f) => {
                let off = if t.high { HIGH_STANDOFF } else { LOW_STANDOFF };
                ([t.pos[0], f.y + f.normal_y * off], f.aisle_y)
            }
            None => (
                [t.pos[0], t.pos[1]],
                aisle_y(t.pos[1], nearest_aisle(t.pos[1])),
            ),
        };
        let cur_aisle = nearest_aisle(py);
        let cur_y = aisle_y(py, cur_aisle);
        let goal_aisle = nearest_aisle(goal_aisle_y);
        let mut wps = Vec::new();
        if (py - cur_y).abs() > 0.3 {
            wps.push([px, cur_y]);
        }
        let same_zone = crate::sim::warehouse::zone_of(px, py)
            == crate::sim::warehouse::zone_of(stand[0], stand[1]);
        if !(same_zone && cur_aisle == goal_aisle) {
            let a = self.graph.aisle_node(px, py, cur_aisle);
            let b = self.graph.aisle_node(stand[0], goal_aisle_y, goal_aisle);
            wps.extend(self.graph.route(a, b));
        }
        wps.push([stand[0], goal_aisle_y]);
        wps.push(stand);
        self.waypoints = wps;
        self.next_wp = 0;
    }
}

fn dist2(p: [f32; 3], g: [f32; 2]) -> f32 {
    ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2)).sqrt()
}

/// Proportional velocity command towards `goal`, turned into an acceleration action.
fn drive(st: &CoalitionState, goal: [f32; 2], stop: bool, max_accel: f32, dt: f32) -> [f32; 2] {
    let d = [goal[0] - st.ugv_pos[0], goal[1] - st.ugv_pos[1]];
    let dist = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-6);
    let speed = if stop {
        (UGV_GAIN * dist).min(UGV_CRUISE)
    } else {
        UGV_CRUISE
    };
    let v = [d[0] / dist * speed, d[1] / dist * speed];
    [0, 1].map(|i| ((v[i] - st.ugv_vel[i]) / (max_accel * dt)).clamp(-1.0, 1.0))
}

/// Brakes the UGV (UAV idle; kept docked when it is).
fn brake(st: &CoalitionState, max_accel: f32, dt: f32) -> [f32; 5] {
    let a = [0, 1].map(|i| (-st.ugv_vel[i] / (max_accel * dt)).clamp(-1.0, 1.0));
    let a_z = if st.docked { DOCKED_A_Z } else { 0.0 };
    [a[0], a[1], 0.0, 0.0, a_z]
}

/// Proportional velocity command for the UAV towards `goal`.
fn fly(
    pos: [f32; 3],
    vel: [f32; 3],
    goal: [f32; 3],
    cruise: f32,
    max_accel: f32,
    dt: f32,
) -> [f32; 3] {
    let d = [0, 1, 2].map(|i| goal[i] - pos[i]);
    let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-6);
    let speed = (UAV_GAIN * dist).min(cruise);
    [0, 1, 2].map(|i| ((d[i] / dist * speed - vel[i]) / (max_accel * dt)).clamp(-1.0, 1.0))
}
