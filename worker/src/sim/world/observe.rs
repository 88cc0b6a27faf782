//! A world's observations (paper §IV-A-2): each coalition's rays over the static scene and the
//! agents and targets, its agents' proprioception, its targets and the route hint, written in
//! `obs.rs`'s layout.

use crate::sim::agents;
use crate::sim::obs::{HitClass, RAY_FEATURES, TARGET_FEATURES};
use crate::sim::ray_scene::{Movable, RaySet};
use crate::sim::sensors::{self, RayCaster};
use crate::sim::warehouse;
use rapier3d::prelude::*;

use super::{TARGET_RADIUS, World};

impl World {
    /// Writes all coalitions' observations (`num_coalitions · obs_dim` floats).
    pub fn observe(&self, obs: &mut [f32]) {
        let d = self.layout.dim();
        // The agents' boxes are the same for every coalition: looked up once a step.
        let mut movables = self.agent_boxes();
        let agents = movables.len();
        for (c, o) in obs
            .chunks_exact_mut(d)
            .enumerate()
            .take(self.coalitions.len())
        {
            movables.truncate(agents);
            self.push_targets(c, &mut movables);
            self.observe_coalition(c, o, &movables);
        }
    }

    /// Selects the ray caster (the default is [`RayCaster::Scene`]; both give the same hits).
    pub fn set_ray_caster(&mut self, rays: RayCaster) {
        self.rays = rays;
    }

    /// What coalition `c`'s rays see besides the static scene: [`agent_boxes`] and `c`'s
    /// unreached targets.
    ///
    /// [`agent_boxes`]: Self::agent_boxes
    pub(super) fn movables(&self, c: usize) -> Vec<Movable> {
        let mut m = self.agent_boxes();
        self.push_targets(c, &mut m);
        m
    }

    /// Every agent's box (coalition k's UGV at index 2k, its UAV at 2k + 1) when the scene
    /// caster casts the rays; nothing otherwise.
    fn agent_boxes(&self) -> Vec<Movable> {
        let cfg = &*self.cfg;
        if !self.casts_scene_rays() {
            return Vec::new();
        }
        let mut m = Vec::with_capacity(2 * self.coalitions.len() + cfg.max_targets);
        for co in &self.coalitions {
            let (g, _) = agents::state(&self.physics, co.bodies.ugv);
            let (a, _) = agents::state(&self.physics, co.bodies.uav);
            m.push(Movable::Box(g.into(), cfg.ugv.half_extents, HitClass::Ugv));
            m.push(Movable::Box(a.into(), cfg.uav.half_extents, HitClass::Uav));
        }
        m
    }

    /// Whether the scene caster casts the rays (the only caster that reads movables).
    fn casts_scene_rays(&self) -> bool {
        self.cfg.sensors.enabled && self.rays == RayCaster::Scene
    }

    /// Appends coalition `c`'s unreached targets to `agent_boxes` when the scene caster casts
    /// the rays.
    fn push_targets(&self, c: usize, agent_boxes: &mut Vec<Movable>) {
        if !self.casts_scene_rays() {
            return;
        }
        let targets = self.coalitions[c].targets.iter().filter(|t| !t.reached);
        agent_boxes.extend(targets.map(|t| Movable::Ball(t.pos, TARGET_RADIUS)));
    }

    /// Casts the rays of coalition `c`'s agent `(body, its index among movables)` from
    /// `origin` into `out`, or writes "no hit" with the sensors off.
    fn cast(
        &self,
        c: usize,
        (body, own): (RigidBodyHandle, usize),
        movables: &[Movable],
        origin: Vector,
        (dirs, rays): (&[Vector], &RaySet),
        out: &mut [f32],
    ) {
        let range = self.cfg.sensors.range;
        match (self.cfg.sensors.enabled, self.rays) {
            (false, _) => sensors::no_hits(out),
            (true, RayCaster::Scene) => {
                sensors::cast_scene_rays(&self.scene, movables, own, origin, rays, range, out)
            }
            (true, RayCaster::Rapier) => {
                sensors::cast_rays(&self.physics, origin, dirs, range, c, body, out)
            }
        }
    }

    /// Writes coalition `c`'s observation (layout in `obs.rs`); `movables` is
    /// [`movables(c)`](Self::movables).
    pub(super) fn observe_coalition(&self, c: usize, o: &mut [f32], movables: &[Movable]) {
        let cfg = &*self.cfg;
        let l = &self.layout;
        let co = &self.coalitions[c];
        let (gp, gv) = agents::state(&self.physics, co.bodies.ugv);
        let (ap, av) = agents::state(&self.physics, co.bodies.uav);
        let ugv_rays = &mut o[..l.ugv_proprio_offset()];
        let ugv = (co.bodies.ugv, 2 * c);
        self.cast(
            c,
            ugv,
            movables,
            gp,
            (&self.ugv_dirs, &self.ugv_rays),
            ugv_rays,
        );
        let g = &mut o[l.ugv_proprio_offset()..l.uav_rays_offset()];
        let gs = cfg.ugv.max_speed;
        let h = warehouse::HALF_SIZE;
        g.copy_from_slice(&[gv.x / gs, gv.y / gs, gp.x / h, gp.y / h]);
        let uav_rays = &mut o[l.uav_rays_offset()..l.uav_proprio_offset()];
        let uav = (co.bodies.uav, 2 * c + 1);
        self.cast(
            c,
            uav,
            movables,
            ap,
            (&self.uav_dirs, &self.uav_rays),
            uav_rays,
        );
        let a = &mut o[l.uav_proprio_offset()..l.targets_offset()];
        let s = cfg.uav.max_speed;
        let rel = (ap - gp) / 20.0;
        a.copy_from_slice(&[
            av.x / s,
            av.y / s,
            av.z / s,
            rel.x,
            rel.y,
            rel.z,
            f32::from(u8::from(co.docked)),
            co.battery / cfg.battery.capacity_s,
            ap.z / warehouse::CEILING,
            f32::from(u8::from(co.uav_disabled)),
        ]);
        let slots = &mut o[l.targets_offset()..l.route_hint_offset()];
        for (k, slot) in slots.chunks_exact_mut(TARGET_FEATURES).enumerate() {
            match co.targets.get(k) {
                Some(t) => {
                    let tp = Vector::from(t.pos);
                    let dg = (tp - gp) / h;
                    let da = (tp - ap) / h;
                    slot.copy_from_slice(&[
                        dg.x,
                        dg.y,
                        dg.z,
                        da.x,
                        da.y,
                        da.z,
                        f32::from(u8::from(t.high)),
                        f32::from(u8::from(t.reached)),
                        1.0,
                    ]);
                }
                None => slot.fill(0.0),
            }
        }
        if let (Some(nav), true) = (&self.nav, l.route_hint) {
            let hint = &mut o[l.route_hint_offset()..l.dim()];
            match &co.route {
                Some(route) => {
                    let p = [gp.x, gp.y];
                    let s = nav.steer(route, p);
                    let (dx, dy) = (s[0] - p[0], s[1] - p[1]);
                    let n = (dx * dx + dy * dy).sqrt();
                    let (ux, uy) = if n > 1e-6 {
                        (dx / n, dy / n)
                    } else {
                        (0.0, 0.0)
                    };
                    let left = (nav.cost_to_go(route, p) / h).min(4.0);
                    hint.copy_from_slice(&[ux, uy, left]);
                }
                None => hint.fill(0.0),
            }
        }
        debug_assert_eq!(RAY_FEATURES * (self.ugv_dirs.len()), l.ugv_proprio_offset());
    }
}
