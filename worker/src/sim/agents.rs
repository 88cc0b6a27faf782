//! UGV and UAV bodies and their control laws: acceleration actions in [−1, 1] scaled by the
//! agent's maximum acceleration, speed limits, ride-on docking and take-off, the battery.
//!
//! Bodies are rapier *dynamic* bodies with rotations locked and no gravity (the UAV
//! hovers; the UGV's z is locked on the floor). Each control step sets the body's velocity to
//! `v + a·a_max·dt` (clamped to the speed limit), where `v` is the velocity rapier left after
//! the previous step's contacts — so walls stop an agent and a push is felt, and the action is
//! a true acceleration.

use super::config::SimConfig;
use super::tags::{self, ColliderTag};
use rapier3d::prelude::*;

/// Height of the UGV body's centre above the floor, m (0.05 m wheel clearance).
pub fn ugv_center_z(cfg: &SimConfig) -> f32 {
    cfg.ugv.half_extents[2] + 0.05
}

/// Height of a docked UAV's centre above its UGV's centre, m.
pub fn dock_offset_z(cfg: &SimConfig) -> f32 {
    cfg.ugv.half_extents[2] + cfg.uav.half_extents[2] + 0.01
}

/// Handles of one coalition's two bodies.
#[derive(Clone, Copy, Debug)]
pub struct AgentBodies {
    /// UGV body.
    pub ugv: RigidBodyHandle,
    /// UAV body.
    pub uav: RigidBodyHandle,
}

/// Inserts coalition `c`'s UGV at (x, y) and its UAV docked on top.
pub fn spawn(physics: &mut PhysicsWorld, cfg: &SimConfig, c: usize, x: f32, y: f32) -> AgentBodies {
    let gz = ugv_center_z(cfg);
    let [hx, hy, hz] = cfg.ugv.half_extents;
    let ugv = RigidBodyBuilder::dynamic()
        .translation(Vector::new(x, y, gz))
        .lock_rotations()
        .enabled_translations(true, true, false)
        .gravity_scale(0.0)
        .can_sleep(false)
        .build();
    let ugv_col = ColliderBuilder::cuboid(hx, hy, hz)
        .density(100.0) // ≈ 38 kg
        .friction(0.0)
        .restitution(0.0)
        .collision_groups(tags::ugv_groups())
        .active_events(ActiveEvents::COLLISION_EVENTS)
        .active_hooks(ActiveHooks::FILTER_CONTACT_PAIRS)
        .user_data(tags::encode(ColliderTag::Ugv(c)))
        .build();
    let (ugv, _) = physics.insert(ugv, ugv_col);
    let [ax, ay, az] = cfg.uav.half_extents;
    let uav = RigidBodyBuilder::dynamic()
        .translation(Vector::new(x, y, gz + dock_offset_z(cfg)))
        .lock_rotations()
        .gravity_scale(0.0)
        .can_sleep(false)
        .build();
    let uav_col = ColliderBuilder::cuboid(ax, ay, az)
        .density(50.0) // ≈ 2 kg
        .friction(0.0)
        .restitution(0.0)
        .collision_groups(tags::uav_groups())
        .active_events(ActiveEvents::COLLISION_EVENTS)
        .active_hooks(ActiveHooks::FILTER_CONTACT_PAIRS)
        .user_data(tags::encode(ColliderTag::Uav(c)))
        .build();
    let (uav, _) = physics.insert(uav, uav_col);
    AgentBodies { ugv, uav }
}

/// Action component, NaN-safe and clamped to [−1, 1].
pub fn clamp_action(a: f32) -> f32 {
    if a.is_nan() { 0.0 } else { a.clamp(-1.0, 1.0) }
}

/// `v + a·a_max·dt`, then clamped to norm `max_speed`.
pub fn accelerate(v: Vector, a: Vector, max_accel: f32, dt: f32, max_speed: f32) -> Vector {
    let v = v + a * (max_accel * dt);
    let s = v.length();
    if s > max_speed {
        v * (max_speed / s)
    } else {
        v
    }
}

/// Moves a body (teleport) and sets its velocity.
pub fn place(physics: &mut PhysicsWorld, body: RigidBodyHandle, pos: Vector, vel: Vector) {
    if let Some(b) = physics.bodies.get_mut(body) {
        b.set_translation(pos, true);
        b.set_linvel(vel, true);
    }
}

/// Position and velocity of a body.
pub fn state(physics: &PhysicsWorld, body: RigidBodyHandle) -> (Vector, Vector) {
    physics
        .bodies
        .get(body)
        .map(|b| (b.translation(), b.linvel()))
        .unwrap_or((Vector::ZERO, Vector::ZERO))
}
