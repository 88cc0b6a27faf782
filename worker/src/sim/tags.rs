//! What each rapier collider stands for (stored in its `user_data`), and the collision
//! groups that decide who touches whom and what rays see.

use rapier3d::prelude::*;

/// Walls, racks, pillars, pallets, the ceiling.
pub const G_STATIC: Group = Group::GROUP_1;
/// The floor: touched only by UAVs (UGVs roll on it with z locked), never counted as a hit.
pub const G_FLOOR: Group = Group::GROUP_2;
/// UGVs.
pub const G_UGV: Group = Group::GROUP_3;
/// UAVs.
pub const G_UAV: Group = Group::GROUP_4;
/// Ray queries; no collider is a member, all colliders accept it.
pub const G_RAY: Group = Group::GROUP_32;
/// First target group bit; coalition c's targets are bit `TARGET_BIT0 + c`.
const TARGET_BIT0: u32 = 4;

/// The target group of coalition `c`.
pub fn target_group(c: usize) -> Group {
    Group::from_bits_truncate(1 << (TARGET_BIT0 + c as u32))
}

/// Collision groups of static obstacles.
pub fn static_groups() -> InteractionGroups {
    InteractionGroups::new(G_STATIC, G_UGV | G_UAV | G_RAY, InteractionTestMode::And)
}
/// Collision groups of the floor.
pub fn floor_groups() -> InteractionGroups {
    InteractionGroups::new(G_FLOOR, G_UAV | G_RAY, InteractionTestMode::And)
}
/// Collision groups of a UGV.
pub fn ugv_groups() -> InteractionGroups {
    InteractionGroups::new(
        G_UGV,
        G_STATIC | G_UGV | G_UAV | G_RAY,
        InteractionTestMode::And,
    )
}
/// Collision groups of a UAV.
pub fn uav_groups() -> InteractionGroups {
    InteractionGroups::new(
        G_UAV,
        G_STATIC | G_FLOOR | G_UGV | G_UAV | G_RAY,
        InteractionTestMode::And,
    )
}
/// Collision groups of coalition `c`'s targets: seen by rays only.
pub fn target_groups(c: usize) -> InteractionGroups {
    InteractionGroups::new(target_group(c), G_RAY, InteractionTestMode::And)
}
/// What coalition `c`'s rays see.
pub fn ray_groups(c: usize) -> InteractionGroups {
    InteractionGroups::new(
        G_RAY,
        G_STATIC | G_FLOOR | G_UGV | G_UAV | target_group(c),
        InteractionTestMode::And,
    )
}

/// Decoded collider identity.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColliderTag {
    /// Wall, rack, pillar, pallet, ceiling.
    Obstacle,
    /// The floor.
    Floor,
    /// UGV of coalition c.
    Ugv(usize),
    /// UAV of coalition c.
    Uav(usize),
    /// Target k of coalition c.
    Target(usize, usize),
}

/// Packs a tag into a collider's `user_data`: kind in bits 0–7, coalition in 8–23, target
/// slot in 24–39.
pub fn encode(tag: ColliderTag) -> u128 {
    let (kind, c, k) = match tag {
        ColliderTag::Obstacle => (0u128, 0, 0),
        ColliderTag::Floor => (1, 0, 0),
        ColliderTag::Ugv(c) => (2, c, 0),
        ColliderTag::Uav(c) => (3, c, 0),
        ColliderTag::Target(c, k) => (4, c, k),
    };
    kind | ((c as u128) << 8) | ((k as u128) << 24)
}

/// Inverse of [`encode`].
pub fn decode(data: u128) -> ColliderTag {
    let c = ((data >> 8) & 0xFFFF) as usize;
    let k = ((data >> 24) & 0xFFFF) as usize;
    match data & 0xFF {
        1 => ColliderTag::Floor,
        2 => ColliderTag::Ugv(c),
        3 => ColliderTag::Uav(c),
        4 => ColliderTag::Target(c, k),
        _ => ColliderTag::Obstacle,
    }
}

/// Physics hook: a coalition's own UGV and UAV never make contact — docking and take-off
/// are handled by the world (the UAV sits in the UGV's dock), not by the solver.
#[derive(Clone, Copy, Debug, Default)]
pub struct OwnPairFilter;

impl PhysicsHooks for OwnPairFilter {
    fn filter_contact_pair(&self, ctx: &PairFilterContext) -> Option<SolverFlags> {
        let a = ctx
            .colliders
            .get(ctx.collider1)
            .map(|c| decode(c.user_data));
        let b = ctx
            .colliders
            .get(ctx.collider2)
            .map(|c| decode(c.user_data));
        match (a, b) {
            (Some(ColliderTag::Ugv(i)), Some(ColliderTag::Uav(j)))
            | (Some(ColliderTag::Uav(i)), Some(ColliderTag::Ugv(j)))
                if i == j =>
            {
                None
            }
            _ => Some(SolverFlags::COMPUTE_RIGID_IMPULSES),
        }
    }
}
