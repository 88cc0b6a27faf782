//! The observation layout of one coalition: sizes, offsets and a self-describing text form
//! (stored in dataset headers so that a dataset recorded for another layout is refused).
//!
//! One coalition's observation is `UGV part ‖ UAV part ‖ target slots`:
//!
//! | part | floats | contents |
//! | --- | --- | --- |
//! | UGV rays | 5·R_g | per ray: hit distance / range (1 = nothing), one-hot {obstacle, UGV, UAV, target} |
//! | UGV proprio | 4 | v_x, v_y / ugv.max_speed; x, y / 25 m |
//! | UAV rays | 5·3·R_a | rings horizontal, +elevation, −elevation; same 5 floats per ray |
//! | UAV proprio | 10 | v_x, v_y, v_z / uav.max_speed; (UAV − UGV) position / 20 m; docked; battery / capacity; z / 7 m; disabled |
//! | target slots | 9·K | per slot: (target − UGV) / 25 m (3); (target − UAV) / 25 m (3); high; reached; present |
//! | route hint (only with `sensors.route_hint`) | 3 | unit (x, y) direction of the route to the current target's stand point; its length / 25 m, ≤ 4 |
//!
//! so `obs_dim = 5·R_g + 4 + 15·R_a + 10 + 9·K (+ 3)`, with R_g = `sensors.ugv_rays`,
//! R_a = `sensors.uav_rays_per_ring`, K = `max_targets`; 210 with the defaults (8, 8, 4).
//! Unused slots are all zeros (present = 0). Rays are cast from the agent's centre.

use super::config::SimConfig;
use serde::{Deserialize, Serialize};

/// Floats per ray: normalised distance + 4-way one-hot.
pub const RAY_FEATURES: usize = 5;
/// UGV proprioception floats.
pub const UGV_PROPRIO: usize = 4;
/// UAV proprioception floats.
pub const UAV_PROPRIO: usize = 10;
/// Floats per target slot.
pub const TARGET_FEATURES: usize = 9;
/// Route-hint floats (`sensors.route_hint`).
pub const ROUTE_HINT: usize = 3;
/// Action floats per coalition: UGV (a_x, a_y), UAV (a_x, a_y, a_z), each in [−1, 1].
pub const ACT_DIM: usize = 5;
/// The action layout, as stored in dataset headers.
pub const ACT_LAYOUT: &str = "ugv.ax,ugv.ay,uav.ax,uav.ay,uav.az in [-1,1] x max_accel";

/// Ray hit classes, in one-hot order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HitClass {
    /// Walls, racks, pillars, pallets, floor, ceiling.
    Obstacle = 0,
    /// Any UGV.
    Ugv = 1,
    /// Any UAV.
    Uav = 2,
    /// One of the observing coalition's unreached targets.
    Target = 3,
}

impl HitClass {
    /// The class whose discriminant is `i`, if any.
    pub fn from_index(i: u8) -> Option<Self> {
        [Self::Obstacle, Self::Ugv, Self::Uav, Self::Target]
            .get(usize::from(i))
            .copied()
    }
}

/// Sizes of one coalition's observation, derived from a config.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObsLayout {
    /// UGV rays R_g.
    pub ugv_rays: usize,
    /// UAV rays per ring R_a (three rings).
    pub uav_rays_per_ring: usize,
    /// Target slots K.
    pub max_targets: usize,
    /// The route-hint block is present (left out of the serialised form when absent, so
    /// dataset headers written before it existed read back unchanged).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub route_hint: bool,
}

impl ObsLayout {
    /// The layout `cfg` produces.
    pub fn from_config(cfg: &SimConfig) -> Self {
        Self {
            ugv_rays: cfg.sensors.ugv_rays,
            uav_rays_per_ring: cfg.sensors.uav_rays_per_ring,
            max_targets: cfg.max_targets,
            route_hint: cfg.sensors.route_hint,
        }
    }

    /// UAV rays in all three rings.
    pub fn uav_rays(&self) -> usize {
        3 * self.uav_rays_per_ring
    }

    /// Offset of the UGV proprioception block.
    pub fn ugv_proprio_offset(&self) -> usize {
        RAY_FEATURES * self.ugv_rays
    }

    /// Offset of the UAV ray block.
    pub fn uav_rays_offset(&self) -> usize {
        self.ugv_proprio_offset() + UGV_PROPRIO
    }

    /// Offset of the UAV proprioception block.
    pub fn uav_proprio_offset(&self) -> usize {
        self.uav_rays_offset() + RAY_FEATURES * self.uav_rays()
    }

    /// Offset of the first target slot.
    pub fn targets_offset(&self) -> usize {
        self.uav_proprio_offset() + UAV_PROPRIO
    }

    /// Offset of the route-hint block (the end of the target slots).
    pub fn route_hint_offset(&self) -> usize {
        self.targets_offset() + TARGET_FEATURES * self.max_targets
    }

    /// `5·R_g + 4 + 15·R_a + 10 + 9·K`, + 3 with the route hint.
    pub fn dim(&self) -> usize {
        self.route_hint_offset() + if self.route_hint { ROUTE_HINT } else { 0 }
    }

    /// A stable, human-readable description of every block; two layouts are compatible
    /// exactly when their descriptions are equal.
    pub fn describe(&self) -> String {
        let mut s = format!(
            "coalition-obs/v1 dim={} ugv_rays={}x[dist,obstacle,ugv,uav,target]@0 \
             ugv_proprio=[vx,vy,x,y]@{} uav_rays=3x{}x[dist,obstacle,ugv,uav,target]@{} \
             uav_proprio=[vx,vy,vz,dx,dy,dz,docked,battery,z,disabled]@{} \
             targets={}x[ugv_dx,ugv_dy,ugv_dz,uav_dx,uav_dy,uav_dz,high,reached,present]@{}",
            self.dim(),
            self.ugv_rays,
            self.ugv_proprio_offset(),
            self.uav_rays_per_ring,
            self.uav_rays_offset(),
            self.uav_proprio_offset(),
            self.max_targets,
            self.targets_offset(),
        );
        if self.route_hint {
            // Only with the hint, so layouts without it keep their description (and datasets).
            s.push_str(&format!(
                " route_hint=[dx,dy,length]@{}",
                self.route_hint_offset()
            ));
        }
        s
    }
}
