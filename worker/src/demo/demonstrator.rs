//! The scripted demonstrator that plays the paper's human operator (§IV-A-3): the UGV
//! drives through the aisles and doorways to each target *in the given order* (the order is
//! not optimised, on purpose); for a high target it parks below it, the UAV takes off,
//! climbs, scans the target, flies back and docks.
//!
//! It reads privileged state (`World::coalition_state`, `World::targets`) like a human
//! watching the scene would, and outputs the coalition's 5-float action. That action is a
//! function of the state alone — the route comes from a cost-to-go field
//! (`navigation.rs` says why), the UAV's phase from what it sees — so the demonstrator also
//! labels states a learner reached (DAgger, `bc.dagger_rows`).

use crate::sim::navigation::{self, CostField, NavGrid};
use crate::sim::warehouse::Warehouse;
use crate::sim::{CoalitionState, Target, World};
use std::sync::Arc;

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
/// Route length left below which the UGV drives straight at its stand point, m.
const FINAL_APPROACH: f32 = 1.5;
/// a_z while the UAV rides docked: a clear "stay docked". With 0, right beside the take-off
/// threshold (0.5), a policy imitating it launches the UAV on a large share of steps through
/// exploration noise alone, so riding docked for hundreds of steps was never learned.
const DOCKED_A_Z: f32 = -1.0;

/// Time over which the UGV corrects a velocity error, s.
const UGV_RESPONSE_TIME: f32 = 0.5;
/// The UAV's, s: shorter, for at 0.5 s its descent overshot the dock (it came down too fast
/// to be caught, sat on the floor until its battery ran out, and was picked up).
const UAV_RESPONSE_TIME: f32 = 0.1;
/// Cost fields kept per demonstrator (one per recent goal).
const CACHED_FIELDS: usize = 8;

/// Scripted controller for one coalition. Its action is a function of the state it reads
/// (the navigation grid and cost fields are caches), so it can also label states a learner
/// reached (DAgger, `bc.dagger_rows`): nothing depends on how the episode got there.
#[derive(Clone, Debug, Default)]
pub struct Demonstrator {
    warehouse: Option<(Warehouse, Arc<NavGrid>)>,
    fields: Vec<CostField>,
}

impl Demonstrator {
    /// A fresh demonstrator.
    pub fn new() -> Self {
        Self::default()
    }

    /// The action for coalition `c` of `world` now: UGV (a_x, a_y), UAV (a_x, a_y, a_z).
    pub fn act(&mut self, world: &World, c: usize) -> [f32; 5] {
        if self
            .warehouse
            .as_ref()
            .is_none_or(|(w, _)| w.layout() != world.warehouse().layout())
        {
            let wh = world.warehouse().clone();
            let grid = NavGrid::shared(&wh);
            self.warehouse = Some((wh, grid));
            self.fields.clear();
        }
        let st = world.coalition_state(c);
        let targets = world.targets(c);
        // Velocity errors are corrected over a response time, not in one control step: a
        // proportional action a learner can imitate, where a one-step (dead-beat) controller
        // is nearly bang-bang in the velocity error.
        let (tau, uav_tau) = (UGV_RESPONSE_TIME, UAV_RESPONSE_TIME);
        let (g_acc, a_acc) = (world.config().ugv.max_accel, world.config().uav.max_accel);
        let next = targets.iter().position(|t| !t.reached).map(|k| targets[k]);
        let hold = brake(&st, g_acc, tau);
        if st.uav_disabled && !st.docked {
            // The battery ran out: fetch the landed UAV (the pick-up is stopping over it).
            let a = drive(&st, [st.uav_pos[0], st.uav_pos[1]], true, g_acc, tau);
            return [a[0], a[1], 0.0, 0.0, 0.0];
        }
        if !st.docked {
            // Airborne: the UGV holds; the UAV scans the current high target or comes home.
            let u = match next.filter(|t| t.high) {
                Some(t) => self.scan(&st, &t, a_acc, uav_tau),
                None => home(&st, a_acc, uav_tau),
            };
            return [hold[0], hold[1], u[0], u[1], u[2]];
        }
        let Some(t) = next else {
            return hold;
        };
        let stand = navigation::stand_point(&self.warehouse.as_ref().expect("set above").0, &t);
        let d = dist2(st.ugv_pos, stand);
        let speed = (st.ugv_vel[0].powi(2) + st.ugv_vel[1].powi(2)).sqrt();
        if t.high && d < 0.15 && speed < 0.15 {
            // Parked below a high target: take off.
            return [hold[0], hold[1], 0.0, 0.0, 1.0];
        }
        let a = self.drive_to(&st, stand, g_acc, tau);
        [a[0], a[1], 0.0, 0.0, DOCKED_A_Z]
    }

    /// UGV action along the cost field to `goal`; straight at it over the last metres.
    fn drive_to(&mut self, st: &CoalitionState, goal: [f32; 2], acc: f32, tau: f32) -> [f32; 2] {
        let k = match self.fields.iter().position(|f| f.goal == goal) {
            Some(k) => k,
            None => {
                let (_, grid) = self.warehouse.as_ref().expect("set in act");
                if self.fields.len() == CACHED_FIELDS {
                    self.fields.remove(0);
                }
                self.fields.push(grid.field(goal));
                self.fields.len() - 1
            }
        };
        let (_, grid) = self.warehouse.as_ref().expect("set in act");
        let p = [st.ugv_pos[0], st.ugv_pos[1]];
        if grid.cost_to_go(&self.fields[k], p) < FINAL_APPROACH {
            drive(st, goal, true, acc, tau)
        } else {
            drive(st, grid.steer(&self.fields[k], p), false, acc, tau)
        }
    }

    /// UAV action for a high target: climb to its height where it is, then fly to it.
    fn scan(&self, st: &CoalitionState, t: &Target, acc: f32, tau: f32) -> [f32; 3] {
        let normal = self.face_normal(t);
        let at = [t.pos[0], t.pos[1] + normal * UAV_STANDOFF, t.pos[2]];
        let far = dist2(st.uav_pos, [at[0], at[1]]) > 0.3;
        let goal = if far && (st.uav_pos[2] - t.pos[2]).abs() > 0.2 {
            [st.uav_pos[0], st.uav_pos[1], t.pos[2]]
        } else {
            at
        };
        fly(st.uav_pos, st.uav_vel, goal, UAV_CRUISE, acc, tau)
    }

    /// Outward normal (y) of the rack face a target sits on; 0 when it is not on a face.
    fn face_normal(&self, t: &Target) -> f32 {
        let (wh, _) = self.warehouse.as_ref().expect("set in act");
        navigation::face_of(wh, t).map_or(0.0, |f| f.normal_y)
    }
}

/// UAV action home: back above the UGV at its height, then a slow descent onto the dock.
fn home(st: &CoalitionState, acc: f32, tau: f32) -> [f32; 3] {
    let (g, u) = (st.ugv_pos, st.uav_pos);
    if dist2(u, [g[0], g[1]]) > 0.3 {
        return fly(u, st.uav_vel, [g[0], g[1], u[2]], UAV_CRUISE, acc, tau);
    }
    let mut cmd = fly(
        u,
        st.uav_vel,
        [g[0], g[1], g[2] + 0.2],
        UAV_CRUISE,
        acc,
        tau,
    );
    if u[2] - g[2] < 1.0 {
        // Final approach: a slow, steady descent so that the dock catches it.
        cmd[2] = ((-DOCK_DESCENT - st.uav_vel[2]) / (acc * tau)).clamp(-1.0, -0.01);
    }
    cmd
}

fn dist2(p: [f32; 3], g: [f32; 2]) -> f32 {
    ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2)).sqrt()
}

/// Proportional velocity command towards `goal`, turned into an acceleration action.
fn drive(st: &CoalitionState, goal: [f32; 2], stop: bool, max_accel: f32, tau: f32) -> [f32; 2] {
    let d = [goal[0] - st.ugv_pos[0], goal[1] - st.ugv_pos[1]];
    let dist = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-6);
    let speed = if stop {
        (UGV_GAIN * dist).min(UGV_CRUISE)
    } else {
        UGV_CRUISE
    };
    let v = [d[0] / dist * speed, d[1] / dist * speed];
    [0, 1].map(|i| ((v[i] - st.ugv_vel[i]) / (max_accel * tau)).clamp(-1.0, 1.0))
}

/// Brakes the UGV (UAV idle; kept docked when it is).
fn brake(st: &CoalitionState, max_accel: f32, tau: f32) -> [f32; 5] {
    let a = [0, 1].map(|i| (-st.ugv_vel[i] / (max_accel * tau)).clamp(-1.0, 1.0));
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
    tau: f32,
) -> [f32; 3] {
    let d = [0, 1, 2].map(|i| goal[i] - pos[i]);
    let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-6);
    let speed = (UAV_GAIN * dist).min(cruise);
    [0, 1, 2].map(|i| ((d[i] / dist * speed - vel[i]) / (max_accel * tau)).clamp(-1.0, 1.0))
}
