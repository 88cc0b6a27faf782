//! Simulator configuration: every tunable number of the warehouse, the agents, the sensors
//! and the reward table, with documented defaults and units, and one `validate()` that names
//! the offending field.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

pub use super::config_error::{ConfigError, parse_toml};
use super::config_error::{integer_in, number_in};

/// Largest number of coalitions in one world. Each coalition's targets get their own
/// collision-group bit so that a coalition's rays see only its own targets (see
/// `sensors.rs`); 16 leaves the other group bits for walls, floor, UGVs, UAVs and rays.
pub const MAX_COALITIONS: usize = 16;
/// Largest number of target slots K.
pub const MAX_TARGET_SLOTS: usize = 32;

/// Warehouse layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// Paper Fig. 3: walls, the cross with doorways, rack rows.
    #[default]
    Simple,
    /// Paper Fig. 13: `Simple` plus pillars and pallets in the aisles.
    Complex,
}

impl Layout {
    /// The lowercase name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Simple => "simple",
            Layout::Complex => "complex",
        }
    }
}

impl fmt::Display for Layout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Layout {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        match s {
            "simple" => Ok(Layout::Simple),
            "complex" => Ok(Layout::Complex),
            other => Err(ConfigError::new(
                "layout",
                format!("must be `simple` or `complex` (got `{other}`)"),
            )),
        }
    }
}

/// The four demonstration scenarios of paper Fig. 4.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scenario {
    /// (a) one low target (UGV's).
    A,
    /// (b) one high target (UAV's).
    B,
    /// (c) one low and one high target in the same sub-zone.
    C,
    /// (d) one low and one high target in different sub-zones.
    D,
}

impl Scenario {
    /// All four, in order.
    pub const ALL: [Scenario; 4] = [Scenario::A, Scenario::B, Scenario::C, Scenario::D];

    /// Lowercase letter.
    pub fn name(self) -> &'static str {
        match self {
            Scenario::A => "a",
            Scenario::B => "b",
            Scenario::C => "c",
            Scenario::D => "d",
        }
    }

    /// Number of targets the scenario places.
    pub fn num_targets(self) -> usize {
        match self {
            Scenario::A | Scenario::B => 1,
            Scenario::C | Scenario::D => 2,
        }
    }
}

impl FromStr for Scenario {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        match s {
            "a" => Ok(Scenario::A),
            "b" => Ok(Scenario::B),
            "c" => Ok(Scenario::C),
            "d" => Ok(Scenario::D),
            other => Err(ConfigError::new(
                "targets.scenario",
                format!("must be one of a, b, c, d (got `{other}`)"),
            )),
        }
    }
}

/// How each coalition's targets are chosen at every episode reset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TargetSelection {
    /// `low` low targets and `high` high targets on random rack faces, in random order.
    Random {
        /// Low targets (UGV's) per coalition.
        low: usize,
        /// High targets (UAV's) per coalition.
        high: usize,
    },
    /// The same positions every episode, in this order (m, world frame). A target is high
    /// when its z is above `ugv.reach_height`.
    Fixed {
        /// Target positions, m.
        positions: Vec<[f32; 3]>,
    },
    /// One of the Fig. 4 demonstration scenarios, targets drawn at random.
    Scenario {
        /// Which scenario.
        scenario: Scenario,
    },
    /// The Fig. 12 path test: one high target at (−5, −5, 5) and one low at (−5, −5, 1).
    PathTest,
}

impl TargetSelection {
    /// Number of targets every episode gets.
    pub fn num_targets(&self) -> usize {
        match self {
            TargetSelection::Random { low, high } => low + high,
            TargetSelection::Fixed { positions } => positions.len(),
            TargetSelection::Scenario { scenario } => scenario.num_targets(),
            TargetSelection::PathTest => 2,
        }
    }
}

/// Where each coalition's UGV (its UAV docked on top) starts an episode.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SpawnSelection {
    /// A random spawn slot on an aisle centre line, anywhere in the warehouse (paper §IV-A-1:
    /// "their initial positions ... were randomly generated").
    #[default]
    Random,
    /// This floor point (m), jittered by up to ±0.3 m in x and y: a fixed task such as the
    /// Fig. 12 path test, where the start should not change between trials. One coalition only.
    Fixed {
        /// x, m.
        x: f32,
        /// y, m.
        y: f32,
    },
}

impl SpawnSelection {
    /// Whether this is the default, a random spawn slot.
    pub fn is_random(&self) -> bool {
        *self == SpawnSelection::Random
    }
}

impl Default for TargetSelection {
    fn default() -> Self {
        TargetSelection::Random { low: 1, high: 1 }
    }
}

/// The extrinsic reward table (DESIGN §2, paper Table 1). Every value is per event.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardTable {
    /// UGV step cost, every step. Default −0.1.
    pub ugv_step: f32,
    /// UAV step cost, every airborne step (a docked UAV rides for free). Default −0.6.
    pub uav_step: f32,
    /// UGV reaches a (low) target. Default +60.
    pub ugv_target: f32,
    /// UAV reaches a bad (low) target; fires on entering its radius. Default −60.
    pub uav_bad_target: f32,
    /// UAV reaches a good (high) target. Default +60.
    pub uav_good_target: f32,
    /// UAV collides with an obstacle (contact start). Default −60.
    pub uav_obstacle_collision: f32,
    /// UAV collides with another agent (contact start). Default −60.
    pub uav_agent_collision: f32,
    /// UGV collides with an obstacle (contact start). Default −30.
    pub ugv_obstacle_collision: f32,
    /// UGV collides with another agent (contact start). Default −30.
    pub ugv_agent_collision: f32,
    /// All of the coalition's targets reached. Default +30.
    pub final_reward: f32,
}

impl Default for RewardTable {
    fn default() -> Self {
        Self {
            ugv_step: -0.1,
            uav_step: -0.6,
            ugv_target: 60.0,
            uav_bad_target: -60.0,
            uav_good_target: 60.0,
            uav_obstacle_collision: -60.0,
            uav_agent_collision: -60.0,
            ugv_obstacle_collision: -30.0,
            ugv_agent_collision: -30.0,
            final_reward: 30.0,
        }
    }
}

/// UGV parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UgvParams {
    /// Maximum planar speed, m/s. Default 2.0.
    pub max_speed: f32,
    /// Acceleration at action 1.0, m/s². Default 4.0.
    pub max_accel: f32,
    /// Box half-extents (x, y, z), m. Default (0.4, 0.3, 0.2).
    pub half_extents: [f32; 3],
    /// Highest target the UGV's scanner reaches, m. Default 1.2 (DESIGN §2).
    pub reach_height: f32,
    /// Horizontal distance from the UGV centre within which it reaches a low target, m.
    /// Default 1.0.
    pub reach_radius: f32,
}

impl Default for UgvParams {
    fn default() -> Self {
        Self {
            max_speed: 2.0,
            max_accel: 4.0,
            half_extents: [0.4, 0.3, 0.2],
            reach_height: 1.2,
            reach_radius: 1.0,
        }
    }
}

/// UAV parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UavParams {
    /// Maximum speed (3-D norm), m/s. Default 3.0.
    pub max_speed: f32,
    /// Acceleration at action 1.0, per axis, m/s². Default 6.0.
    pub max_accel: f32,
    /// Box half-extents (x, y, z), m. Default (0.25, 0.25, 0.08).
    pub half_extents: [f32; 3],
    /// 3-D distance from the UAV centre within which it reaches a target, m. Default 0.8.
    pub reach_radius: f32,
    /// Horizontal distance from the UGV centre within which a descending UAV docks, m.
    /// Default 0.6.
    pub dock_radius: f32,
    /// Largest UAV–UGV relative speed at which docking happens, m/s. Default 1.5.
    pub dock_max_rel_speed: f32,
    /// A docked UAV takes off when its a_z action exceeds this. Default 0.5.
    pub takeoff_threshold: f32,
    /// Upward speed given at take-off, m/s. Default 1.0.
    pub takeoff_speed: f32,
    /// Descent speed of a UAV forced down by an empty battery, m/s. Default 1.0.
    pub forced_landing_speed: f32,
}

impl Default for UavParams {
    fn default() -> Self {
        Self {
            max_speed: 3.0,
            max_accel: 6.0,
            half_extents: [0.25, 0.25, 0.08],
            reach_radius: 0.8,
            dock_radius: 0.6,
            dock_max_rel_speed: 1.5,
            takeoff_threshold: 0.5,
            takeoff_speed: 1.0,
            forced_landing_speed: 1.0,
        }
    }
}

/// UAV battery. Capacity is in seconds of flight: the default 15 s at the UAV's 3 m/s is at
/// most 45 m of flight, i.e. a round trip of about 20 m — less than the distance from a random
/// start to most targets through the doorways (typically 25–60 m), but ample from a UGV parked
/// under a high target (take-off, ≤ 6 m climb, return: ≈ 4–6 s). So the coalition is needed
/// (paper Fig. 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BatteryParams {
    /// Full charge, seconds of airborne time. Default 15.0.
    pub capacity_s: f32,
    /// Charge gained per second docked, seconds of flight per second. Default 3.0
    /// (a full recharge in 5 s).
    pub recharge_rate: f32,
}

impl Default for BatteryParams {
    fn default() -> Self {
        Self {
            capacity_s: 15.0,
            recharge_rate: 3.0,
        }
    }
}

/// Ray-cast sensors (ML-Agents `RayPerceptionSensor` form: per ray the normalised hit
/// distance and a one-hot of what was hit).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorParams {
    /// Cast rays at all. When false the ray part of the observation keeps its size and reads
    /// "nothing hit" (used by `coalition bench sim` to measure the sensors' share). Default true.
    pub enabled: bool,
    /// Ray length, m. Default 20 (paper §IV-A-1).
    pub range: f32,
    /// UGV horizontal rays, evenly spaced over 360°. Default 8.
    pub ugv_rays: usize,
    /// UAV rays per ring; the UAV has three rings (horizontal, +elevation, −elevation).
    /// Default 8 (24 rays in all).
    pub uav_rays_per_ring: usize,
    /// Elevation of the UAV's upper and lower rings, degrees. Default 45 (paper §IV-A-1).
    pub uav_ring_elevation_deg: f32,
    /// A route-hint sensor, not in the paper: 3 more observation floats, the direction (unit
    /// x, y) in which the route to the current target's stand point leaves the UGV and its
    /// remaining length / 25 m (capped at 4) — what a warehouse robot's map-based planner
    /// gives. The paper's agents navigate from rays and positions alone. Default false (left
    /// out of the serialised form then, so configs without it hash as before and their
    /// datasets stay valid).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub route_hint: bool,
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            enabled: true,
            range: 20.0,
            ugv_rays: 8,
            uav_rays_per_ring: 8,
            uav_ring_elevation_deg: 45.0,
            route_hint: false,
        }
    }
}

/// The whole simulator configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Warehouse layout. Default `simple`.
    pub layout: Layout,
    /// Coalitions (UGV + UAV pairs) per world, 1..=16. Default 1 (the paper's experiments use 5).
    pub coalitions: usize,
    /// Target slots K in the observation, ≥ the number of targets per episode, ≤ 32. Default 4.
    pub max_targets: usize,
    /// How targets are chosen. Default random, 1 low + 1 high per coalition.
    pub targets: TargetSelection,
    /// Where episodes start. Default random. Left out of the serialised form when random, so
    /// that datasets and checkpoints written before this field existed keep their config hash.
    #[serde(skip_serializing_if = "SpawnSelection::is_random")]
    pub spawn: SpawnSelection,
    /// Episode truncation, control steps. Default 3000 (150 s; the demonstrator's longest
    /// scenario (d) episodes take ≈ 2000).
    pub max_steps: usize,
    /// Control step, s. Default 0.05 (20 Hz, the paper's sensor rate).
    pub dt: f32,
    /// Physics sub-steps per control step. Default 1.
    pub substeps: usize,
    /// Extrinsic rewards.
    pub reward: RewardTable,
    /// UGV parameters.
    pub ugv: UgvParams,
    /// UAV parameters.
    pub uav: UavParams,
    /// UAV battery.
    pub battery: BatteryParams,
    /// Ray-cast sensors.
    pub sensors: SensorParams,
    /// Record each episode's per-step positions into its `EpisodeInfo`. Default false.
    pub record_trajectory: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            layout: Layout::Simple,
            coalitions: 1,
            max_targets: 4,
            targets: TargetSelection::default(),
            spawn: SpawnSelection::Random,
            max_steps: 3000,
            dt: 0.05,
            substeps: 1,
            reward: RewardTable::default(),
            ugv: UgvParams::default(),
            uav: UavParams::default(),
            battery: BatteryParams::default(),
            sensors: SensorParams::default(),
            record_trajectory: false,
        }
    }
}

impl SimConfig {
    /// Parses a TOML document (unknown fields and layouts are refused) and validates it.
    pub fn from_toml_str(s: &str) -> Result<Self, ConfigError> {
        let cfg: SimConfig = parse_toml(s, "config")?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every field; the error names the first offending one and its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        integer_in("coalitions", self.coalitions, 1, MAX_COALITIONS)?;
        integer_in("max_targets", self.max_targets, 1, MAX_TARGET_SLOTS)?;
        integer_in("max_steps", self.max_steps, 1, 10_000_000)?;
        number_in("dt", self.dt, 0.001, 0.5)?;
        integer_in("substeps", self.substeps, 1, 64)?;
        let n = self.targets.num_targets();
        match &self.targets {
            TargetSelection::Random { low, high } => {
                integer_in("targets.low", *low, 0, MAX_TARGET_SLOTS)?;
                integer_in("targets.high", *high, 0, MAX_TARGET_SLOTS)?;
                if low + high == 0 {
                    return Err(ConfigError::new(
                        "targets.high",
                        "low + high must be at least 1 (got 0)",
                    ));
                }
            }
            TargetSelection::Fixed { positions } => {
                if positions.is_empty() {
                    return Err(ConfigError::new(
                        "targets.positions",
                        "must list at least one position",
                    ));
                }
                for (i, p) in positions.iter().enumerate() {
                    number_in(&format!("targets.positions[{i}].x"), p[0], -24.5, 24.5)?;
                    number_in(&format!("targets.positions[{i}].y"), p[1], -24.5, 24.5)?;
                    number_in(&format!("targets.positions[{i}].z"), p[2], 0.1, 6.9)?;
                }
            }
            TargetSelection::Scenario { .. } | TargetSelection::PathTest => {}
        }
        if let SpawnSelection::Fixed { x, y } = self.spawn {
            number_in("spawn.x", x, -24.0, 24.0)?;
            number_in("spawn.y", y, -24.0, 24.0)?;
            if self.coalitions > 1 {
                return Err(ConfigError::new(
                    "spawn.kind",
                    format!(
                        "`fixed` starts every coalition at one point, so it needs coalitions = 1 \
                         (got {})",
                        self.coalitions
                    ),
                ));
            }
            let margin = self.ugv.half_extents[0].max(self.ugv.half_extents[1]) + 0.4;
            if !crate::sim::warehouse::Warehouse::new(self.layout).is_free(x, y, margin) {
                return Err(ConfigError::new(
                    "spawn.x",
                    format!(
                        "({x}, {y}) is inside or within {margin} m of a wall, rack or obstacle \
                         of the `{}` layout",
                        self.layout.name()
                    ),
                ));
            }
        }
        if n > self.max_targets {
            return Err(ConfigError::new(
                "max_targets",
                format!(
                    "must be at least the number of targets per episode, {n} (got {})",
                    self.max_targets
                ),
            ));
        }
        let r = &self.reward;
        for (name, v) in [
            ("ugv_step", r.ugv_step),
            ("uav_step", r.uav_step),
            ("ugv_target", r.ugv_target),
            ("uav_bad_target", r.uav_bad_target),
            ("uav_good_target", r.uav_good_target),
            ("uav_obstacle_collision", r.uav_obstacle_collision),
            ("uav_agent_collision", r.uav_agent_collision),
            ("ugv_obstacle_collision", r.ugv_obstacle_collision),
            ("ugv_agent_collision", r.ugv_agent_collision),
            ("final_reward", r.final_reward),
        ] {
            number_in(&format!("reward.{name}"), v, -1.0e4, 1.0e4)?;
        }
        let g = &self.ugv;
        number_in("ugv.max_speed", g.max_speed, 0.01, 20.0)?;
        number_in("ugv.max_accel", g.max_accel, 0.01, 100.0)?;
        for (i, h) in g.half_extents.iter().enumerate() {
            number_in(&format!("ugv.half_extents[{i}]"), *h, 0.05, 1.0)?;
        }
        number_in("ugv.reach_height", g.reach_height, 0.2, 3.0)?;
        number_in("ugv.reach_radius", g.reach_radius, 0.1, 5.0)?;
        let a = &self.uav;
        number_in("uav.max_speed", a.max_speed, 0.01, 20.0)?;
        number_in("uav.max_accel", a.max_accel, 0.01, 100.0)?;
        for (i, h) in a.half_extents.iter().enumerate() {
            number_in(&format!("uav.half_extents[{i}]"), *h, 0.02, 1.0)?;
        }
        number_in("uav.reach_radius", a.reach_radius, 0.1, 5.0)?;
        number_in("uav.dock_radius", a.dock_radius, 0.05, 2.0)?;
        number_in("uav.dock_max_rel_speed", a.dock_max_rel_speed, 0.01, 20.0)?;
        number_in("uav.takeoff_threshold", a.takeoff_threshold, 0.0, 0.99)?;
        number_in("uav.takeoff_speed", a.takeoff_speed, 0.01, 20.0)?;
        number_in(
            "uav.forced_landing_speed",
            a.forced_landing_speed,
            0.01,
            20.0,
        )?;
        let b = &self.battery;
        number_in("battery.capacity_s", b.capacity_s, 0.05, 1.0e5)?;
        number_in("battery.recharge_rate", b.recharge_rate, 0.0, 1.0e3)?;
        let s = &self.sensors;
        number_in("sensors.range", s.range, 0.5, 100.0)?;
        integer_in("sensors.ugv_rays", s.ugv_rays, 0, 256)?;
        integer_in("sensors.uav_rays_per_ring", s.uav_rays_per_ring, 0, 256)?;
        number_in(
            "sensors.uav_ring_elevation_deg",
            s.uav_ring_elevation_deg,
            0.0,
            89.0,
        )?;
        Ok(())
    }
}
