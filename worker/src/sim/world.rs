//! One warehouse world: the rapier scene, N coalitions, their targets, one control step
//! (actions → physics → events → rewards → observations) and per-coalition resets.
//!
//! **Episodes of several coalitions.** Each coalition's episode ends on its own: when all its
//! targets are reached (terminated) or after `max_steps` (truncated). A finished coalition is
//! reset on its own at once — its UGV is teleported to a free spawn slot (≥ 3 m from every
//! other agent) with its UAV docked and a full battery, and new targets are drawn — while the
//! other coalitions carry on. So every agent is always live, and the `obs` row of a finished
//! agent holds the first observation of its next episode, while `final_obs` holds the last
//! observation of the finished one (the trainer bootstraps truncation from it).
//!
//! **Determinism.** `reset(seed)` rebuilds the whole rapier scene from scratch, so an episode
//! depends only on the seed and the actions, bit for bit on one build. Every random draw comes
//! from the world's [`Rng`] in a fixed order.

use super::agents::{self, AgentBodies};
use super::config::{Scenario, SimConfig, SpawnSelection, TargetSelection};
use super::episode::{Collisions, EpisodeInfo, Target, Trajectory, TrajectoryPoint};
use super::navigation::{self, CostField, NavGrid};
use super::obs::{ACT_DIM, HitClass, ObsLayout, RAY_FEATURES, TARGET_FEATURES};
use super::ray_scene::{Movable, RaySet, StaticScene};
use super::reward::RewardEvent;
use super::rng::Rng;
use super::sensors::{self, RayCaster};
use super::tags::{self, ColliderTag};
use super::warehouse::{self, Warehouse};
use rapier3d::prelude::*;
use std::sync::{Arc, Mutex};

/// Radius of a target's (ray-visible) sensor ball, m.
pub const TARGET_RADIUS: f32 = 0.25;
/// Smallest distance between a spawning agent and any other agent, m.
const SPAWN_CLEARANCE: f32 = 3.0;

/// Collects contact starts during a rapier step (rapier calls the handler through `&self`).
#[derive(Default)]
struct ContactStarts(Mutex<Vec<(ColliderHandle, ColliderHandle)>>);

impl EventHandler for ContactStarts {
    fn handle_collision_event(
        &self,
        _bodies: &RigidBodySet,
        _colliders: &ColliderSet,
        event: CollisionEvent,
        _pair: Option<&ContactPair>,
    ) {
        if let CollisionEvent::Started(a, b, flags) = event
            && !flags.contains(CollisionEventFlags::SENSOR)
            && let Ok(mut v) = self.0.lock()
        {
            v.push((a, b));
        }
    }

    fn handle_contact_force_event(
        &self,
        _dt: Real,
        _bodies: &RigidBodySet,
        _colliders: &ColliderSet,
        _pair: &ContactPair,
        _force: Real,
    ) {
    }

    fn handle_soft_body_tear_event(&self, _: &SoftBodySet, _: &SoftBodyTearEvent) {}
}

/// Privileged, read-only state of one coalition (for the demonstrator, tests and render).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoalitionState {
    /// UGV centre, m.
    pub ugv_pos: [f32; 3],
    /// UGV velocity, m/s.
    pub ugv_vel: [f32; 3],
    /// UAV centre, m.
    pub uav_pos: [f32; 3],
    /// UAV velocity, m/s.
    pub uav_vel: [f32; 3],
    /// UAV docked on the UGV.
    pub docked: bool,
    /// Battery left, seconds of flight.
    pub battery_s: f32,
    /// UAV disabled by an empty battery (until its UGV picks it up from the floor).
    pub uav_disabled: bool,
    /// Steps into the current episode.
    pub steps: usize,
}

/// One coalition's episode bookkeeping.
struct Coalition {
    bodies: AgentBodies,
    target_colliders: Vec<ColliderHandle>,
    targets: Vec<Target>,
    /// The UAV is inside a low target's radius (bad-target events fire on entry only).
    uav_inside: Vec<bool>,
    docked: bool,
    battery: f32,
    uav_disabled: bool,
    steps: usize,
    episode_return: f32,
    collisions: Collisions,
    bad_targets: u32,
    airborne_steps: u32,
    battery_failure: bool,
    trajectory: Vec<TrajectoryPoint>,
    /// Reward accumulated during the current step.
    step_reward: f32,
    /// Cost-to-go to the current target's stand point (`sensors.route_hint`).
    route: Option<CostField>,
}

/// One simulated warehouse with its coalitions.
pub struct World {
    cfg: Arc<SimConfig>,
    warehouse: Arc<Warehouse>,
    layout: ObsLayout,
    physics: PhysicsWorld,
    starts: ContactStarts,
    scratch: Vec<(ColliderHandle, ColliderHandle)>,
    coalitions: Vec<Coalition>,
    ugv_dirs: Vec<Vector>,
    uav_dirs: Vec<Vector>,
    /// The same directions for the scene caster.
    ugv_rays: RaySet,
    uav_rays: RaySet,
    rays: RayCaster,
    scene: StaticScene,
    rng: Rng,
    /// The floor grid of the route-hint sensor (`sensors.route_hint`).
    nav: Option<Arc<NavGrid>>,
}

impl World {
    /// A world for a validated `cfg`, reset with `seed`.
    pub fn new(cfg: Arc<SimConfig>, warehouse: Arc<Warehouse>, seed: u64) -> Self {
        let s = &cfg.sensors;
        let el = s.uav_ring_elevation_deg.to_radians();
        let ugv_dirs: Vec<Vector> = sensors::ring(s.ugv_rays, 0.0).collect();
        let uav_dirs: Vec<Vector> = sensors::ring(s.uav_rays_per_ring, 0.0)
            .chain(sensors::ring(s.uav_rays_per_ring, el))
            .chain(sensors::ring(s.uav_rays_per_ring, -el))
            .collect();
        let mut w = Self {
            scene: StaticScene::new(&warehouse, cfg.sensors.range),
            ugv_rays: RaySet::new(&ugv_dirs),
            uav_rays: RaySet::new(&uav_dirs),
            layout: ObsLayout::from_config(&cfg),
            cfg,
            warehouse,
            physics: PhysicsWorld::new(),
            starts: ContactStarts::default(),
            scratch: Vec::new(),
            coalitions: Vec::new(),
            ugv_dirs,
            uav_dirs,
            rays: RayCaster::default(),
            rng: Rng::new(seed),
            nav: None,
        };
        if w.cfg.sensors.route_hint {
            w.nav = Some(NavGrid::shared(&w.warehouse));
        }
        w.reset(seed);
        w
    }

    /// Rebuilds the scene and starts a new episode for every coalition.
    pub fn reset(&mut self, seed: u64) {
        self.rng = Rng::new(seed);
        let cfg = self.cfg.clone();
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::ZERO;
        physics.integration_parameters.dt = cfg.dt / cfg.substeps as f32;
        for b in self.warehouse.boxes() {
            let [hx, hy, hz] = b.half_extents();
            let [cx, cy, cz] = b.center();
            physics.insert_collider(
                ColliderBuilder::cuboid(hx, hy, hz)
                    .translation(Vector::new(cx, cy, cz))
                    .friction(0.0)
                    .collision_groups(tags::static_groups())
                    .user_data(tags::encode(ColliderTag::Obstacle)),
                None,
            );
        }
        let h = warehouse::HALF_SIZE;
        physics.insert_collider(
            ColliderBuilder::cuboid(h, h, 0.5)
                .translation(Vector::new(0.0, 0.0, -0.5))
                .friction(0.0)
                .collision_groups(tags::floor_groups())
                .user_data(tags::encode(ColliderTag::Floor)),
            None,
        );
        physics.insert_collider(
            ColliderBuilder::cuboid(h, h, 0.5)
                .translation(Vector::new(0.0, 0.0, warehouse::CEILING + 0.5))
                .friction(0.0)
                .collision_groups(tags::static_groups())
                .user_data(tags::encode(ColliderTag::Obstacle)),
            None,
        );
        self.physics = physics;
        self.coalitions.clear();
        // Bodies are created far apart below the floor's level of interest, then each
        // coalition is placed by the same code path as an auto-reset.
        for c in 0..cfg.coalitions {
            let bodies =
                agents::spawn(&mut self.physics, &cfg, c, -100.0 - 10.0 * c as f32, -100.0);
            let target_colliders = (0..cfg.max_targets)
                .map(|k| {
                    self.physics.insert_collider(
                        ColliderBuilder::ball(TARGET_RADIUS)
                            .sensor(true)
                            .translation(Vector::new(0.0, 0.0, -50.0))
                            .collision_groups(tags::target_groups(c))
                            .user_data(tags::encode(ColliderTag::Target(c, k)))
                            .enabled(false),
                        None,
                    )
                })
                .collect();
            self.coalitions.push(Coalition {
                bodies,
                target_colliders,
                targets: Vec::with_capacity(cfg.max_targets),
                uav_inside: Vec::with_capacity(cfg.max_targets),
                docked: true,
                battery: cfg.battery.capacity_s,
                uav_disabled: false,
                steps: 0,
                episode_return: 0.0,
                collisions: Collisions::default(),
                bad_targets: 0,
                airborne_steps: 0,
                battery_failure: false,
                trajectory: Vec::new(),
                step_reward: 0.0,
                route: None,
            });
        }
        for c in 0..cfg.coalitions {
            self.reset_coalition(c);
            self.update_route(c);
        }
        // The BVH is filled by the first physics step; fill it now so the first observation's
        // rays see the walls (agents and targets are synced by `refresh_queries`).
        let params = self.physics.integration_parameters;
        let pred = params.prediction_distance();
        for (h, col) in self.physics.colliders.iter() {
            if col.is_enabled() && col.parent().is_none() {
                let aabb = col.compute_collision_aabb(pred);
                self.physics.broad_phase.set_aabb(&params, h, aabb);
            }
        }
        self.refresh_queries();
    }

    /// The observation layout.
    pub fn obs_layout(&self) -> ObsLayout {
        self.layout
    }

    /// The config.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The static geometry.
    pub fn warehouse(&self) -> &Warehouse {
        &self.warehouse
    }

    /// Number of coalitions.
    pub fn num_coalitions(&self) -> usize {
        self.coalitions.len()
    }

    /// Coalition `c`'s targets in the current episode, in their given order.
    pub fn targets(&self, c: usize) -> &[Target] {
        &self.coalitions[c].targets
    }

    /// Privileged state of coalition `c`.
    pub fn coalition_state(&self, c: usize) -> CoalitionState {
        let co = &self.coalitions[c];
        let (gp, gv) = agents::state(&self.physics, co.bodies.ugv);
        let (ap, av) = agents::state(&self.physics, co.bodies.uav);
        CoalitionState {
            ugv_pos: gp.into(),
            ugv_vel: gv.into(),
            uav_pos: ap.into(),
            uav_vel: av.into(),
            docked: co.docked,
            battery_s: co.battery,
            uav_disabled: co.uav_disabled,
            steps: co.steps,
        }
    }

    /// The underlying rapier world (read-only), e.g. for custom queries in tests.
    pub fn physics(&self) -> &PhysicsWorld {
        &self.physics
    }

    /// Teleports coalition `c`'s UGV (and UAV, if docked) to (x, y) with zero velocity. For
    /// tests and scripted set-ups; the next step sees the new position.
    pub fn teleport_ugv(&mut self, c: usize, x: f32, y: f32) {
        let z = agents::ugv_center_z(&self.cfg);
        let co = &self.coalitions[c];
        let (ugv, uav, docked) = (co.bodies.ugv, co.bodies.uav, co.docked);
        agents::place(&mut self.physics, ugv, Vector::new(x, y, z), Vector::ZERO);
        if docked {
            let dz = agents::dock_offset_z(&self.cfg);
            agents::place(
                &mut self.physics,
                uav,
                Vector::new(x, y, z + dz),
                Vector::ZERO,
            );
        }
        self.refresh_queries();
    }

    /// Teleports coalition `c`'s UAV to `pos` (undocking it) with zero velocity.
    pub fn teleport_uav(&mut self, c: usize, pos: [f32; 3]) {
        let uav = self.coalitions[c].bodies.uav;
        self.coalitions[c].docked = false;
        agents::place(&mut self.physics, uav, Vector::from(pos), Vector::ZERO);
        self.refresh_queries();
    }

    /// Makes the query pipeline (`RayCaster::Rapier`) see teleported bodies and moved targets
    /// at once (rays of the auto-reset observation), by syncing their colliders' poses and BVH
    /// leaves. Rapier would otherwise only pick up the change in the next step; contacts are
    /// updated there. The scene caster reads body positions and targets directly.
    fn refresh_queries(&mut self) {
        let params = self.physics.integration_parameters;
        let pred = params.prediction_distance();
        for co in &self.coalitions {
            for body in [co.bodies.ugv, co.bodies.uav] {
                let Some(b) = self.physics.bodies.get(body) else {
                    continue;
                };
                let pose = *b.position();
                for &h in b.colliders() {
                    if let Some(col) = self.physics.colliders.get_mut(h) {
                        col.set_position(pose);
                        let aabb = col.compute_collision_aabb(pred);
                        self.physics.broad_phase.set_aabb(&params, h, aabb);
                    }
                }
            }
            for &h in &co.target_colliders {
                if let Some(col) = self.physics.colliders.get(h)
                    && col.is_enabled()
                {
                    let aabb = col.compute_collision_aabb(pred);
                    self.physics.broad_phase.set_aabb(&params, h, aabb);
                }
            }
        }
    }

    /// Starts a new episode for coalition `c`: spawn slot, docked UAV, full battery, targets.
    fn reset_coalition(&mut self, c: usize) {
        let cfg = self.cfg.clone();
        let spawns = self.warehouse.spawns();
        let slot = match cfg.spawn {
            SpawnSelection::Random => {
                // A random slot at least SPAWN_CLEARANCE from every other live agent.
                let others: Vec<Vector> = (0..self.coalitions.len())
                    .filter(|&o| o != c)
                    .flat_map(|o| {
                        let b = self.coalitions[o].bodies;
                        [
                            agents::state(&self.physics, b.ugv).0,
                            agents::state(&self.physics, b.uav).0,
                        ]
                    })
                    .collect();
                let mut slot = spawns[self.rng.below(spawns.len())];
                for _ in 0..64 {
                    let free = others.iter().all(|p| {
                        (p.x - slot[0]).powi(2) + (p.y - slot[1]).powi(2) >= SPAWN_CLEARANCE.powi(2)
                    });
                    if free {
                        break;
                    }
                    slot = spawns[self.rng.below(spawns.len())];
                }
                slot
            }
            // One coalition only (validated), so there is no other agent to keep clear of.
            SpawnSelection::Fixed { x, y } => [x, y],
        };
        let jx = self.rng.uniform(-0.3, 0.3);
        let jy = self.rng.uniform(-0.3, 0.3);
        let (x, y) = (slot[0] + jx, slot[1] + jy);
        let gz = agents::ugv_center_z(&cfg);
        let dz = agents::dock_offset_z(&cfg);
        let bodies = self.coalitions[c].bodies;
        agents::place(
            &mut self.physics,
            bodies.ugv,
            Vector::new(x, y, gz),
            Vector::ZERO,
        );
        agents::place(
            &mut self.physics,
            bodies.uav,
            Vector::new(x, y, gz + dz),
            Vector::ZERO,
        );

        let targets = draw_targets(&cfg, &self.warehouse, &mut self.rng);
        let co = &mut self.coalitions[c];
        co.targets.clear();
        co.targets.extend(targets);
        co.uav_inside.clear();
        co.uav_inside.resize(co.targets.len(), false);
        for (k, &h) in co.target_colliders.iter().enumerate() {
            if let Some(col) = self.physics.colliders.get_mut(h) {
                match co.targets.get(k) {
                    Some(t) => {
                        col.set_translation(Vector::from(t.pos));
                        col.set_enabled(true);
                    }
                    None => col.set_enabled(false),
                }
            }
        }
        co.docked = true;
        co.battery = cfg.battery.capacity_s;
        co.uav_disabled = false;
        co.steps = 0;
        co.episode_return = 0.0;
        co.collisions = Collisions::default();
        co.bad_targets = 0;
        co.airborne_steps = 0;
        co.battery_failure = false;
        co.trajectory.clear();
        if cfg.record_trajectory {
            co.trajectory.push(TrajectoryPoint {
                ugv: [x, y, gz],
                uav: [x, y, gz + dz],
                docked: true,
            });
        }
    }

    /// Writes all coalitions' observations (`num_coalitions · obs_dim` floats).
    pub fn observe(&self, obs: &mut [f32]) {
        let d = self.layout.dim();
        for (c, o) in obs
            .chunks_exact_mut(d)
            .enumerate()
            .take(self.coalitions.len())
        {
            self.observe_coalition(c, o);
        }
    }

    /// Selects the ray caster (the default is [`RayCaster::Scene`]; both give the same hits).
    pub fn set_ray_caster(&mut self, rays: RayCaster) {
        self.rays = rays;
    }

    /// What coalition `c`'s rays see besides the static scene: every agent's box (coalition
    /// k's UGV at index 2k, its UAV at 2k + 1), then `c`'s unreached targets.
    fn movables(&self, c: usize) -> Vec<Movable> {
        let cfg = &*self.cfg;
        let mut m = Vec::with_capacity(2 * self.coalitions.len() + cfg.max_targets);
        for co in &self.coalitions {
            let (g, _) = agents::state(&self.physics, co.bodies.ugv);
            let (a, _) = agents::state(&self.physics, co.bodies.uav);
            m.push(Movable::Box(g.into(), cfg.ugv.half_extents, HitClass::Ugv));
            m.push(Movable::Box(a.into(), cfg.uav.half_extents, HitClass::Uav));
        }
        let targets = self.coalitions[c].targets.iter().filter(|t| !t.reached);
        m.extend(targets.map(|t| Movable::Ball(t.pos, TARGET_RADIUS)));
        m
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

    /// Writes coalition `c`'s observation (layout in `obs.rs`).
    fn observe_coalition(&self, c: usize, o: &mut [f32]) {
        let cfg = &*self.cfg;
        let l = &self.layout;
        let co = &self.coalitions[c];
        let (gp, gv) = agents::state(&self.physics, co.bodies.ugv);
        let (ap, av) = agents::state(&self.physics, co.bodies.uav);
        let movables = match (cfg.sensors.enabled, self.rays) {
            (true, RayCaster::Scene) => self.movables(c),
            _ => Vec::new(),
        };
        let ugv_rays = &mut o[..l.ugv_proprio_offset()];
        let ugv = (co.bodies.ugv, 2 * c);
        self.cast(
            c,
            ugv,
            &movables,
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
            &movables,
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
            self.observe_coalition(c, &mut out.final_obs[c * d..(c + 1) * d]);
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
    fn update_route(&mut self, c: usize) {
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

/// Draws one episode's targets for `cfg.targets`.
pub fn draw_targets(cfg: &SimConfig, wh: &Warehouse, rng: &mut Rng) -> Vec<Target> {
    let reach = cfg.ugv.reach_height;
    let fixed = |p: [f32; 3]| Target {
        pos: p,
        high: p[2] > reach,
        reached: false,
    };
    let mut out = Vec::new();
    match &cfg.targets {
        TargetSelection::Fixed { positions } => out.extend(positions.iter().map(|&p| fixed(p))),
        TargetSelection::PathTest => {
            out.push(fixed([-5.0, -5.0, 5.0]));
            out.push(fixed([-5.0, -5.0, 1.0]));
        }
        TargetSelection::Random { low, high } => {
            let mut classes: Vec<bool> = std::iter::repeat_n(false, *low)
                .chain(std::iter::repeat_n(true, *high))
                .collect();
            rng.shuffle(&mut classes);
            for high in classes {
                let t = face_target(cfg, wh, rng, None, high, &out);
                out.push(t);
            }
        }
        TargetSelection::Scenario { scenario } => match scenario {
            Scenario::A => out.push(face_target(cfg, wh, rng, None, false, &out)),
            Scenario::B => out.push(face_target(cfg, wh, rng, None, true, &out)),
            Scenario::C | Scenario::D => {
                let z1 = rng.below(4);
                let z2 = if *scenario == Scenario::C {
                    z1
                } else {
                    (z1 + 1 + rng.below(3)) % 4
                };
                // Target order is random, as a human operator would get them.
                let low_first = rng.below(2) == 0;
                let (za, ha, zb, hb) = if low_first {
                    (z1, false, z2, true)
                } else {
                    (z1, true, z2, false)
                };
                let a = face_target(cfg, wh, rng, Some(za), ha, &out);
                out.push(a);
                let b = face_target(cfg, wh, rng, Some(zb), hb, &out);
                out.push(b);
            }
        },
    }
    out
}

/// A random point on a rack face (in `zone` if given), low or high, reachable along a clear
/// approach from its aisle and ≥ 1.5 m from the targets already drawn.
fn face_target(
    cfg: &SimConfig,
    wh: &Warehouse,
    rng: &mut Rng,
    zone: Option<usize>,
    high: bool,
    others: &[Target],
) -> Target {
    let reach = cfg.ugv.reach_height;
    let faces: Vec<_> = wh
        .faces()
        .iter()
        .filter(|f| zone.is_none_or(|z| f.zone == z))
        .collect();
    let mut last = None;
    for _ in 0..100 {
        let f = faces[rng.below(faces.len())];
        let x = rng.uniform(f.x0 + 0.8, f.x1 - 0.8);
        let z = if high {
            rng.uniform((reach + 1.3).max(2.5), warehouse::RACK_HEIGHT - 0.2)
        } else {
            rng.uniform(0.4, (reach - 0.1).max(0.45))
        };
        let t = Target {
            pos: [x, f.y, z],
            high,
            reached: false,
        };
        last = Some(t);
        let stand = f.y + f.normal_y * 0.8;
        let clear = wh.segment_clear([x, f.aisle_y], [x, stand], 0.45);
        let apart = others.iter().all(|o| {
            (o.pos[0] - x).powi(2) + (o.pos[1] - f.y).powi(2) + (o.pos[2] - z).powi(2) >= 2.25
        });
        if clear && apart {
            return t;
        }
    }
    // Unreachable in practice (most faces are clear); the last draw is still on a face.
    last.unwrap_or(Target {
        pos: [0.0, 0.0, 1.0],
        high,
        reached: false,
    })
}
