//! One control step of a world, in its numbered phases: actions → velocities, docking and
//! take-off, physics, contacts and targets, battery, rewards, episode ends and resets, and
//! the observations.

use crate::sim::agents;
use crate::sim::config::SimConfig;
use crate::sim::episode::{EpisodeInfo, Trajectory, TrajectoryPoint};
use crate::sim::navigation;
use crate::sim::obs::ACT_DIM;
use crate::sim::reward::RewardEvent;
use crate::sim::tags::{self, ColliderTag};
use rapier3d::prelude::*;

use super::World;

impl World {
    /// One control step for every coalition. `actions` holds `ACT_DIM` floats per coalition;
    /// the other buffers one entry (or `obs_dim` floats) per coalition. Finished episodes are
    /// appended to `finished` (with `world` set to `world_index`), their last observation
    /// written to `final_obs`, and the coalition reset.
    pub fn step(&mut self, actions: &[f32], out: StepOut<'_>, world_index: usize) {
        let cfg = self.cfg.clone();
        let dt = cfg.dt;
        let n = self.coalitions.len();
        // 1. Actions → velocities.
        let mut may_dock = [false; crate::sim::config::MAX_COALITIONS];
        for c in 0..n {
            let a = &actions[c * ACT_DIM..(c + 1) * ACT_DIM];
            let a: [f32; ACT_DIM] = std::array::from_fn(|i| agents::clamp_action(a[i]));
            let co = &mut self.coalitions[c];
            co.step_reward = 0.0;
            let (_, gv) = agents::state(&self.physics, co.bodies.ugv);
            let gv = agents::accelerate(
                Vector::new(gv.x, gv.y, 0.0),
                Vector::new(a[0], a[1], 0.0),
                cfg.ugv.max_accel,
                dt,
                cfg.ugv.max_speed,
            );
            if let Some(b) = self.physics.bodies.get_mut(co.bodies.ugv) {
                b.set_linvel(gv, true);
            }
            may_dock[c] = a[4] <= 0.0;
            let (_, av) = agents::state(&self.physics, co.bodies.uav);
            let uav_v = if co.uav_disabled {
                Vector::new(0.0, 0.0, -cfg.uav.forced_landing_speed)
            } else if co.docked {
                if a[4] > cfg.uav.takeoff_threshold && co.battery > 0.0 {
                    co.docked = false;
                    gv + Vector::new(0.0, 0.0, cfg.uav.takeoff_speed)
                } else {
                    gv
                }
            } else {
                agents::accelerate(
                    av,
                    Vector::new(a[2], a[3], a[4]),
                    cfg.uav.max_accel,
                    dt,
                    cfg.uav.max_speed,
                )
            };
            if let Some(b) = self.physics.bodies.get_mut(co.bodies.uav) {
                b.set_linvel(uav_v, true);
            }
        }
        // 2. Physics.
        for _ in 0..cfg.substeps {
            self.physics
                .step_with_events(&tags::OwnPairFilter, &self.starts);
        }
        // 3. Contact starts → collision events.
        if let Ok(mut v) = self.starts.0.lock() {
            std::mem::swap(&mut *v, &mut self.scratch);
        }
        for i in 0..self.scratch.len() {
            let (h1, h2) = self.scratch[i];
            let t1 = self.tag(h1);
            let t2 = self.tag(h2);
            self.count_contact(t1, t2);
            self.count_contact(t2, t1);
        }
        self.scratch.clear();
        // 4. Agents: docking, battery, targets, step costs.
        let reach_g = cfg.ugv.reach_radius;
        let reach_a = cfg.uav.reach_radius;
        #[allow(
            clippy::needless_range_loop,
            reason = "c indexes coalitions, may_dock and the output rows while physics is borrowed"
        )]
        for c in 0..n {
            let bodies = self.coalitions[c].bodies;
            let (gp, gv) = agents::state(&self.physics, bodies.ugv);
            let (mut ap, av) = agents::state(&self.physics, bodies.uav);
            let co = &mut self.coalitions[c];
            co.steps += 1;
            let mut events: [Option<RewardEvent>; 2] = [Some(RewardEvent::UgvStep), None];
            if co.uav_disabled && landed_on_reach(&cfg, gp, gv, ap) {
                // Picked up: an empty battery is not an absorbing dead end (DESIGN §2) — the
                // UGV that drives over its landed UAV carries and recharges it again (the
                // docked branch below snaps it onto the dock).
                co.uav_disabled = false;
                co.docked = true;
            }
            if co.docked {
                co.battery =
                    (co.battery + cfg.battery.recharge_rate * dt).min(cfg.battery.capacity_s);
                // Carried: snap onto the dock (the solver moved both by the same velocity).
                ap = gp + Vector::new(0.0, 0.0, agents::dock_offset_z(&cfg));
                agents::place(&mut self.physics, bodies.uav, ap, gv);
            } else if !co.uav_disabled {
                events[1] = Some(RewardEvent::UavStep);
                co.airborne_steps += 1;
                co.battery -= dt;
                if co.battery <= 0.0 {
                    co.battery = 0.0;
                    co.uav_disabled = true;
                    co.battery_failure = true;
                }
                let rel = ap - gp;
                let h0 = agents::dock_offset_z(&cfg);
                let rel_v = (av - gv).length();
                // Docking needs a descent onto the dock: a UAV that just took off (still
                // inside the dock window, climbing or hovering) is not caught again.
                if !co.uav_disabled
                    && may_dock[c]
                    && av.z - gv.z < -0.05
                    && rel.z >= h0 - 0.3
                    && rel.z <= h0 + 0.25
                    && rel.x * rel.x + rel.y * rel.y <= cfg.uav.dock_radius.powi(2)
                    && rel_v <= cfg.uav.dock_max_rel_speed
                {
                    co.docked = true;
                    ap = gp + Vector::new(0.0, 0.0, h0);
                    agents::place(&mut self.physics, bodies.uav, ap, gv);
                }
            }
            let mut step_events: [Option<RewardEvent>; 8] = [None; 8];
            let mut ne = 0;
            let uav_scans = !co.docked && !co.uav_disabled;
            let was_done = co.targets.iter().all(|t| t.reached);
            for k in 0..co.targets.len() {
                let t = co.targets[k];
                if t.reached {
                    continue;
                }
                let tp = Vector::from(t.pos);
                if !t.high {
                    let d = Vector::new(tp.x - gp.x, tp.y - gp.y, 0.0).length();
                    if d <= reach_g && t.pos[2] <= cfg.ugv.reach_height {
                        co.targets[k].reached = true;
                        push(&mut step_events, &mut ne, RewardEvent::UgvTarget);
                        continue;
                    }
                }
                let inside = uav_scans && (tp - ap).length() <= reach_a;
                if t.high {
                    if inside {
                        co.targets[k].reached = true;
                        push(&mut step_events, &mut ne, RewardEvent::UavGoodTarget);
                    }
                } else {
                    if inside && !co.uav_inside[k] {
                        co.bad_targets += 1;
                        push(&mut step_events, &mut ne, RewardEvent::UavBadTarget);
                    }
                    co.uav_inside[k] = inside;
                }
            }
            let all = co.targets.iter().all(|t| t.reached);
            if all && !was_done {
                push(&mut step_events, &mut ne, RewardEvent::AllTargetsReached);
            }
            for e in events.iter().chain(step_events.iter()).flatten() {
                co.step_reward += cfg.reward.value(*e);
            }
            for (k, &h) in co.target_colliders.iter().enumerate() {
                if co.targets.get(k).is_some_and(|t| t.reached)
                    && let Some(col) = self.physics.colliders.get_mut(h)
                    && col.is_enabled()
                {
                    col.set_enabled(false);
                }
            }
            if cfg.record_trajectory {
                co.trajectory.push(TrajectoryPoint {
                    ugv: gp.into(),
                    uav: ap.into(),
                    docked: co.docked,
                });
            }
            co.episode_return += co.step_reward;
            out.rewards[c] = co.step_reward;
            out.terminated[c] = all;
            out.truncated[c] = !all && co.steps >= cfg.max_steps;
        }
        // 5. Finished episodes: final observation, info, reset.
        let d = self.layout.dim();
        let mut any_reset = false;
        for c in 0..n {
            if !(out.terminated[c] || out.truncated[c]) {
                continue;
            }
            self.update_route(c);
            let movables = self.movables(c);
            self.observe_coalition(c, &mut out.final_obs[c * d..(c + 1) * d], &movables);
            let co = &mut self.coalitions[c];
            let trajectory = cfg.record_trajectory.then(|| Trajectory {
                layout: cfg.layout,
                targets: co.targets.clone(),
                points: std::mem::take(&mut co.trajectory),
            });
            out.finished.push(EpisodeInfo {
                world: world_index,
                coalition: c,
                agent: world_index * n + c,
                episode_return: co.episode_return,
                steps: co.steps,
                success: out.terminated[c],
                terminated: out.terminated[c],
                truncated: out.truncated[c],
                collisions: co.collisions,
                targets_total: co.targets.len() as u32,
                targets_reached: co.targets.iter().filter(|t| t.reached).count() as u32,
                bad_targets: co.bad_targets,
                uav_airborne_steps: co.airborne_steps,
                battery_failure: co.battery_failure,
                trajectory,
            });
            self.reset_coalition(c);
            any_reset = true;
        }
        if any_reset {
            self.refresh_queries();
        }
        // 6. Observations.
        for c in 0..n {
            self.update_route(c);
        }
        self.observe(out.obs);
    }

    /// Points coalition `c`'s route hint at its current (first unreached) target's stand
    /// point; a Dijkstra over the floor grid only when that target changes.
    pub(super) fn update_route(&mut self, c: usize) {
        let Some(nav) = &self.nav else {
            return;
        };
        let co = &mut self.coalitions[c];
        let goal = co
            .targets
            .iter()
            .find(|t| !t.reached)
            .map(|t| navigation::stand_point(&self.warehouse, t));
        match goal {
            Some(g) if co.route.as_ref().is_none_or(|r| r.goal != g) => {
                co.route = Some(nav.field(g));
            }
            Some(_) => {}
            None => co.route = None,
        }
    }

    fn tag(&self, h: ColliderHandle) -> ColliderTag {
        self.physics
            .colliders
            .get(h)
            .map(|c| tags::decode(c.user_data))
            .unwrap_or(ColliderTag::Obstacle)
    }

    /// Counts a contact start from `me`'s side and adds its reward.
    fn count_contact(&mut self, me: ColliderTag, other: ColliderTag) {
        let other_is_agent = matches!(other, ColliderTag::Ugv(_) | ColliderTag::Uav(_));
        // Touching the floor is landing, not a collision.
        let other_is_obstacle = matches!(other, ColliderTag::Obstacle);
        let r = &self.cfg.reward;
        match me {
            ColliderTag::Ugv(c) => {
                let co = &mut self.coalitions[c];
                if other_is_agent {
                    co.collisions.ugv_agent += 1;
                    co.step_reward += r.value(RewardEvent::UgvAgentCollision);
                } else if other_is_obstacle {
                    co.collisions.ugv_obstacle += 1;
                    co.step_reward += r.value(RewardEvent::UgvObstacleCollision);
                }
            }
            ColliderTag::Uav(c) => {
                let co = &mut self.coalitions[c];
                if other_is_agent {
                    co.collisions.uav_agent += 1;
                    co.step_reward += r.value(RewardEvent::UavAgentCollision);
                } else if other_is_obstacle {
                    co.collisions.uav_obstacle += 1;
                    co.step_reward += r.value(RewardEvent::UavObstacleCollision);
                }
            }
            _ => {}
        }
    }
}

/// A disabled UAV lies on the floor within the dock radius of its slow-moving UGV.
fn landed_on_reach(cfg: &SimConfig, gp: Vector, gv: Vector, ap: Vector) -> bool {
    let landed = ap.z <= cfg.uav.half_extents[2] + 0.1;
    let (dx, dy) = (ap.x - gp.x, ap.y - gp.y);
    landed
        && dx * dx + dy * dy <= cfg.uav.dock_radius.powi(2)
        && gv.length() <= cfg.uav.dock_max_rel_speed
}

fn push(events: &mut [Option<RewardEvent>; 8], n: &mut usize, e: RewardEvent) {
    if *n < events.len() {
        events[*n] = Some(e);
        *n += 1;
    }
}

/// The output buffers of one world's step, all sized for its coalitions.
pub struct StepOut<'a> {
    /// Observations after the step (auto-reset ones for finished coalitions).
    pub obs: &'a mut [f32],
    /// Last observations of finished episodes (rows of unfinished coalitions untouched).
    pub final_obs: &'a mut [f32],
    /// Rewards of the step.
    pub rewards: &'a mut [f32],
    /// All targets reached.
    pub terminated: &'a mut [bool],
    /// `max_steps` reached.
    pub truncated: &'a mut [bool],
    /// Finished episodes are appended here.
    pub finished: &'a mut Vec<EpisodeInfo>,
}
