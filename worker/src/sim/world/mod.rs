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
use super::config::{SimConfig, SpawnSelection};
use super::episode::{Collisions, Target, TrajectoryPoint};
use super::navigation::{CostField, NavGrid};
use super::obs::ObsLayout;
use super::ray_scene::{RaySet, StaticScene};
use super::rng::Rng;
use super::sensors::{self, RayCaster};
use super::tags::{self, ColliderTag};
use super::targets::draw_targets;
use super::warehouse::{self, Warehouse};
use rapier3d::prelude::*;
use std::sync::{Arc, Mutex};

mod observe;
mod step;
pub use step::StepOut;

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
    scene: Arc<StaticScene>,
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
            scene: StaticScene::shared(&warehouse, cfg.sensors.range),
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
}
