//! Ray-cast sensors over the rapier scene (paper §IV-A-1: 20 m, UGV horizontal, UAV
//! horizontal and ±45° rings), written in the ML-Agents `RayPerceptionSensor` form.
//!
//! Rays go through rapier's query pipeline (the broad-phase BVH shared with collision
//! detection), filtered by collision groups so a coalition's rays see walls, racks, every
//! agent and only its *own* unreached targets, never the casting body itself.

use super::obs::{HitClass, RAY_FEATURES};
use super::tags::{self, ColliderTag};
use rapier3d::prelude::*;

/// Unit directions of a ring of `n` rays at `elevation` radians, starting along +x.
pub fn ring(n: usize, elevation: f32) -> impl Iterator<Item = Vector> {
    let (se, ce) = elevation.sin_cos();
    (0..n).map(move |i| {
        let az = std::f32::consts::TAU * i as f32 / n as f32;
        let (sa, ca) = az.sin_cos();
        Vector::new(ce * ca, ce * sa, se)
    })
}

/// Casts `dirs` from `origin` for coalition `coalition`, excluding `own_body`, and writes
/// `RAY_FEATURES` floats per ray into `out`.
pub fn cast_rays(
    physics: &PhysicsWorld,
    origin: Vector,
    dirs: &[Vector],
    range: f32,
    coalition: usize,
    own_body: RigidBodyHandle,
    out: &mut [f32],
) {
    let filter = QueryFilter::new()
        .groups(tags::ray_groups(coalition))
        .exclude_rigid_body(own_body);
    let query = physics.query_pipeline_with_filter(filter);
    for (dir, o) in dirs.iter().zip(out.chunks_exact_mut(RAY_FEATURES)) {
        let ray = Ray::new(origin, *dir);
        o.fill(0.0);
        match query.cast_ray(&ray, range, true) {
            Some((handle, toi)) => {
                o[0] = toi / range;
                let class = match physics
                    .colliders
                    .get(handle)
                    .map(|c| tags::decode(c.user_data))
                {
                    Some(ColliderTag::Ugv(_)) => HitClass::Ugv,
                    Some(ColliderTag::Uav(_)) => HitClass::Uav,
                    Some(ColliderTag::Target(..)) => HitClass::Target,
                    _ => HitClass::Obstacle,
                };
                o[1 + class as usize] = 1.0;
            }
            None => o[0] = 1.0,
        }
    }
}

/// Writes "nothing hit" for every ray (sensors switched off).
pub fn no_hits(out: &mut [f32]) {
    for o in out.chunks_exact_mut(RAY_FEATURES) {
        o.fill(0.0);
        o[0] = 1.0;
    }
}
