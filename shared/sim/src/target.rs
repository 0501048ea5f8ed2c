//! The target: a 2D vehicle at a fixed altitude with independent x and y acceleration commands.
//!
//! Each axis runs its own saturated PD controller towards the current goal, so the two axes
//! arrive at different times and paths bend, as the paper's decoupled target does. Obstacles are
//! avoided by planning rather than steering: a goal is accepted only if the whole deterministic
//! path to it, simulated with the very function that moves the target, stays clear until the
//! target has settled there. The real path is a prefix of that simulated one, so the target can
//! never touch an obstacle.

use crate::config::TargetConfig;
use crate::math::{Real, Vec2};
use crate::obstacles::Sphere;

/// The target's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetState {
    /// Horizontal position; the altitude is fixed by the config.
    pub position: Vec2,
    /// Horizontal velocity.
    pub velocity: Vec2,
    /// Where the target is driving to.
    pub goal: Vec2,
    /// Control steps until the planner may try for a new goal again after failing to find one.
    pub replan_cooldown: u32,
}

/// An obstacle's cross-section at the target's altitude, grown by the target's radius and
/// clearance: the target's centre must stay outside it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blocker {
    /// Centre in the horizontal plane.
    pub centre: Vec2,
    /// Squared radius of the forbidden disc.
    pub radius_sq: Real,
}

/// Control steps the planner waits after failing to find a clear goal.
const REPLAN_COOLDOWN_STEPS: u32 = 25;
/// A leg is finished, for the planner, once the target is this close to its goal and this slow.
const SETTLED_M: Real = 0.02;

/// The discs at the target's altitude that its centre must avoid, one per obstacle that reaches it.
pub fn blockers(config: &TargetConfig, obstacles: &[Sphere], out: &mut Vec<Blocker>) {
    out.clear();
    for sphere in obstacles {
        let reach = sphere.radius + config.radius_m + config.clearance_m;
        let dz = sphere.centre.z - config.altitude_m;
        if dz.abs() < reach {
            out.push(Blocker { centre: sphere.centre.xy(), radius_sq: reach * reach - dz * dz });
        }
    }
}

/// True when the target's centre at `position` keeps clear of every blocker.
pub fn is_clear(position: &Vec2, blockers: &[Blocker]) -> bool {
    blockers.iter().all(|b| (position - b.centre).norm_squared() >= b.radius_sq)
}

/// One control step of the per-axis goal controller and a semi-implicit Euler update.
pub fn step(config: &TargetConfig, dt_s: Real, state: &mut TargetState) {
    let (a_max, v_max) = (config.accel_max_m_s2, config.speed_max_m_s);
    let error = state.goal - state.position;
    let accel = (error * config.position_gain_per_s2 - state.velocity * config.damping_gain_per_s)
        .map(|a| a.clamp(-a_max, a_max));
    state.velocity = (state.velocity + accel * dt_s).map(|v| v.clamp(-v_max, v_max));
    state.position += state.velocity * dt_s;
    state.replan_cooldown = state.replan_cooldown.saturating_sub(1);
}

/// Simulates the target from `state` towards `goal` until it settles; true if it stays clear.
pub fn leg_is_clear(config: &TargetConfig, dt_s: Real, state: &TargetState, goal: Vec2, blockers: &[Blocker]) -> bool {
    let mut probe = TargetState { goal, ..*state };
    for _ in 0..config.max_leg_steps {
        step(config, dt_s, &mut probe);
        if !is_clear(&probe.position, blockers) {
            return false;
        }
        if (probe.goal - probe.position).norm() < SETTLED_M && probe.velocity.norm() < SETTLED_M {
            return true;
        }
    }
    false
}

/// Draws goals uniformly over the arena until one has a clear leg; keeps the current goal (whose
/// own leg was verified) when none of `goal_attempts` does, and waits before trying again.
pub fn plan(
    config: &TargetConfig,
    dt_s: Real,
    arena_size_m: [Real; 2],
    blockers: &[Blocker],
    rng: &mut impl rand::Rng,
    state: &mut TargetState,
) {
    for _ in 0..config.goal_attempts {
        let goal =
            Vec2::new((rng.random::<Real>() - 0.5) * arena_size_m[0], (rng.random::<Real>() - 0.5) * arena_size_m[1]);
        if leg_is_clear(config, dt_s, state, goal, blockers) {
            state.goal = goal;
            return;
        }
    }
    state.replan_cooldown = REPLAN_COOLDOWN_STEPS;
}

/// True when the target is close enough to its goal to plan the next one.
pub fn wants_new_goal(config: &TargetConfig, state: &TargetState) -> bool {
    state.replan_cooldown == 0 && (state.goal - state.position).norm() < config.goal_tolerance_m
}
