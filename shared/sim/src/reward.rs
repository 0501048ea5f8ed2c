//! The paper's reward, Eq. 8-13, each term kept apart for logging.

use crate::config::RewardConfig;
use crate::math::Real;

/// The reward of one control step, term by term (`#[repr(C)]` so it can sit in shared memory).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardTerms {
    /// R_horizontal of Eq. 10, before the visibility weight.
    pub horizontal: f32,
    /// R_vertical of Eq. 11, before the visibility weight.
    pub vertical: f32,
    /// R_visibility of Eq. 9: w (R_horizontal + R_vertical).
    pub visibility: f32,
    /// R_safe_distance of Eq. 12.
    pub safe_distance: f32,
    /// R_occlusion.
    pub occlusion: f32,
    /// R_collision of Eq. 13.
    pub collision: f32,
    /// Shaping beyond the paper's R (the clearance term and the extra collision penalty of
    /// [`RewardConfig`]), part of the learning signal only; 0 with the defaults.
    pub shaping: f32,
}

impl RewardTerms {
    /// R of Eq. 8: the sum of the visibility, safe-distance, occlusion and collision terms.
    pub fn total(&self) -> f32 {
        self.visibility + self.safe_distance + self.occlusion + self.collision
    }

    /// The reward the learner trains on: R of Eq. 8 plus the shaping, which evaluations leave out.
    pub fn learning_signal(&self) -> f32 {
        self.total() + self.shaping
    }
}

/// What the geometry says about one step, the inputs of the reward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepGeometry {
    /// Horizontal angle γ of the target in the camera frame.
    pub gamma_rad: Real,
    /// Vertical angle ψ of the target in the camera frame.
    pub psi_rad: Real,
    /// Distance between tracker and target centres.
    pub distance_m: Real,
    /// Whether an (inflated) obstacle occludes the line of sight.
    pub occluded: bool,
    /// Whether the tracker touches an obstacle or the ground.
    pub collided: bool,
    /// Distance from the tracker's collision sphere to the nearest obstacle surface or the
    /// ground; only measured while the clearance term is on (infinite otherwise).
    pub clearance_m: Real,
}

/// Eq. 10: -s (e^{|γ| - α/2} - e^{-α/2}); zero with the target on the optical axis.
pub fn horizontal(scale: Real, gamma_rad: Real, hfov_rad: Real) -> Real {
    -scale * ((gamma_rad.abs() - 0.5 * hfov_rad).exp() - (-0.5 * hfov_rad).exp())
}

/// Eq. 11: -s e^{|ψ| - β/2} once |ψ| >= β/2 (the target leaves the image vertically), else 0.
pub fn vertical(scale: Real, psi_rad: Real, vfov_rad: Real) -> Real {
    if psi_rad.abs() >= 0.5 * vfov_rad { -scale * (psi_rad.abs() - 0.5 * vfov_rad).exp() } else { 0.0 }
}

/// All terms for one step; `hfov_rad` and `vfov_rad` are the camera's α and β.
pub fn reward(config: &RewardConfig, hfov_rad: Real, vfov_rad: Real, g: &StepGeometry) -> RewardTerms {
    let horizontal = horizontal(config.visibility_scale, g.gamma_rad, hfov_rad);
    let vertical = vertical(config.visibility_scale, g.psi_rad, vfov_rad);
    let in_band = (config.distance_min_m..=config.distance_max_m).contains(&g.distance_m);
    RewardTerms {
        horizontal: horizontal as f32,
        vertical: vertical as f32,
        visibility: (config.visibility_weight * (horizontal + vertical)) as f32,
        safe_distance: if in_band { 0.0 } else { -config.safe_distance_penalty as f32 },
        occlusion: if g.occluded { -config.occlusion_penalty as f32 } else { 0.0 },
        collision: if g.collided { -config.collision_penalty as f32 } else { 0.0 },
        shaping: shaping(config, g) as f32,
    }
}

/// The learning-only terms: the clearance cost, linear from `clearance_penalty` at contact to 0
/// at `clearance_m`, and the extra collision penalty.
fn shaping(config: &RewardConfig, g: &StepGeometry) -> Real {
    let clearance = if config.clearance_m > 0.0 {
        -config.clearance_penalty * (1.0 - g.clearance_m.max(0.0) / config.clearance_m).max(0.0)
    } else {
        0.0
    };
    let collision = if g.collided { -config.extra_collision_penalty } else { 0.0 };
    clearance + collision
}

/// Whether a step ends the episode: a collision or leaving the safe distance band.
pub fn terminates(config: &RewardConfig, g: &StepGeometry) -> bool {
    g.collided || !(config.distance_min_m..=config.distance_max_m).contains(&g.distance_m)
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// It reached the time limit.
    TimeLimit,
    /// The tracker hit an obstacle or the ground.
    Collision,
    /// The tracker left the distance band around the target.
    DistanceBand,
}

impl Ending {
    /// The ending of an episode whose last step scored `terms`, `truncated` if by the time limit.
    pub fn of(terms: &RewardTerms, truncated: bool) -> Ending {
        if truncated {
            Ending::TimeLimit
        } else if terms.collision < 0.0 {
            Ending::Collision
        } else {
            Ending::DistanceBand
        }
    }
}

impl std::fmt::Display for Ending {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Ending::TimeLimit => "reached the time limit",
            Ending::Collision => "collided",
            Ending::DistanceBand => "left the distance band",
        })
    }
}
