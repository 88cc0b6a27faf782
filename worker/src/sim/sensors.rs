//! Ray-cast sensors over the rapier scene (paper §IV-A-1: 20 m, UGV horizontal, UAV
//! horizontal and ±45° rings), written in the ML-Agents `RayPerceptionSensor` form.
//!
//! A coalition's rays see walls, racks, every agent and only its *own* unreached targets,
//! never the casting body itself. Two casters give the same hits: [`RayCaster::Scene`] (the
//! default, `ray_scene.rs`: a flat scan of the scene's boxes and balls) and
//! [`RayCaster::Rapier`] (rapier's query pipeline, filtered by collision groups), kept as the
//! reference the tests and `coalition bench sim` compare against.

use super::obs::{HitClass, RAY_FEATURES};
use super::ray_scene::{self, Movable, RaySet, StaticScene};
use super::tags::{self, ColliderTag};
use rapier3d::prelude::*;

/// Which implementation casts the sensors' rays.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RayCaster {
    /// The flat scan of `ray_scene.rs`.
    #[default]
    Scene,
    /// Rapier's query pipeline.
    Rapier,
}

/// Writes one ray's `RAY_FEATURES` floats: distance / range (1 = nothing), one-hot class.
fn write_hit(o: &mut [f32], range: f32, hit: Option<(f32, HitClass)>) {
    o.fill(0.0);
    match hit {
        Some((toi, class)) => {
            o[0] = toi / range;
            o[1 + class as usize] = 1.0;
        }
        None => o[0] = 1.0,
    }
}

/// [`cast_rays`] with [`RayCaster::Scene`]: `movables` are every agent box and the
/// coalition's unreached targets, `skip` the casting body's index among them.
pub fn cast_scene_rays(
    scene: &StaticScene,
    movables: &[Movable],
    skip: usize,
    origin: Vector,
    rays: &RaySet,
    range: f32,
    out: &mut [f32],
) {
    let mut rows = out.chunks_exact_mut(RAY_FEATURES);
    ray_scene::cast(scene, movables, skip, origin, rays, range, |hit| {
        if let Some(o) = rows.next() {
            write_hit(o, range, hit);
        }
    });
}

/// Unit directions of a ring of `n` rays at `elevation` radians, starting along +x.
pub fn ring(n: usize, elevation: f32) -> impl Iterator<Item = Vector> {
    let (se, ce) = elevation.sin_cos();
    (0..n).map(move |i| {
        let az = std::f32::consts::TAU * i as f32 / n as f32;
        let (sa, ca) = az.sin_cos();
        Vector::new(ce * ca, ce * sa, se)
    })
}

/// Casts `dirs` from `origin` for coalition `coalition` through rapier's query pipeline,
/// excluding `own_body`, and writes `RAY_FEATURES` floats per ray into `out`.
pub fn cast_rays(
    physics: &PhysicsWorld,
    origin: Vector,
    dirs: &[Vector],
    range: f32,
    coalition: usize,
    own_body: RigidBodyHandle,
    out: &mut [f32],
) {
    // A collider disabled this step (a target just reached) keeps its BVH leaf until the
    // next physics step; without the predicate the rays would still see that target once.
    let enabled = |_: ColliderHandle, c: &Collider| c.is_enabled();
    let filter = QueryFilter::new()
        .groups(tags::ray_groups(coalition))
        .exclude_rigid_body(own_body)
        .predicate(&enabled);
    let query = physics.query_pipeline_with_filter(filter);
    for (dir, o) in dirs.iter().zip(out.chunks_exact_mut(RAY_FEATURES)) {
        let ray = Ray::new(origin, *dir);
        let hit = query.cast_ray(&ray, range, true).map(|(handle, toi)| {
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
            (toi, class)
        });
        write_hit(o, range, hit);
    }
}

/// Writes "nothing hit" for every ray (sensors switched off).
pub fn no_hits(out: &mut [f32]) {
    for o in out.chunks_exact_mut(RAY_FEATURES) {
        o.fill(0.0);
        o[0] = 1.0;
    }
}
