//! Observation layouts: the teacher's state vector and the student's proprioception, defined once.
//!
//! All relative quantities are expressed in the tracker's body frame (x forward, y left, z up), in
//! SI units; scaling is the learner's running normaliser's job. The student's depth image is a
//! separate `width x height` buffer (see [`crate::Camera`]).
//!
//! Proprioception, [`PROPRIO_LEN`] = 18 floats, shared by both policies:
//!
//! | offset | len | content |
//! |---|---|---|
//! | [`PROPRIO_VELOCITY`] | 3 | tracker linear velocity, body frame |
//! | [`PROPRIO_ATTITUDE`] | 9 | rotation matrix world-from-body, row-major (no quaternion sign ambiguity) |
//! | [`PROPRIO_TARGET_POSITION`] | 3 | target centre minus tracker position, body frame |
//! | [`PROPRIO_TARGET_VELOCITY`] | 3 | target velocity minus tracker velocity, body frame |
//!
//! Teacher state, [`TEACHER_LEN`] = 50 floats: [`OBSTACLE_SLOTS`] obstacle slots of
//! [`OBSTACLE_SLOT_LEN`] floats, nearest by surface distance first, each the centre minus the
//! tracker position in the body frame, then the radius. With fewer obstacles than slots, the
//! farthest of them fills the rest (a slot of zeros would read as an obstacle at the tracker's
//! own position); with none, every slot is zeros. Then the proprioception block, at
//! [`TEACHER_PROPRIO`].

use crate::math::{Mat3, Vec3};
use std::ops::Range;

/// Obstacles the teacher sees (the paper's n).
pub const OBSTACLE_SLOTS: usize = 8;
/// Floats per obstacle slot: relative position (3) and radius (1).
pub const OBSTACLE_SLOT_LEN: usize = 4;
/// Floats of the proprioception block.
pub const PROPRIO_LEN: usize = 18;
/// Tracker velocity in the proprioception block.
pub const PROPRIO_VELOCITY: Range<usize> = 0..3;
/// Tracker attitude in the proprioception block.
pub const PROPRIO_ATTITUDE: Range<usize> = 3..12;
/// Target relative position in the proprioception block.
pub const PROPRIO_TARGET_POSITION: Range<usize> = 12..15;
/// Target relative velocity in the proprioception block.
pub const PROPRIO_TARGET_VELOCITY: Range<usize> = 15..18;
/// Obstacle slots in the teacher state.
pub const TEACHER_OBSTACLES: Range<usize> = 0..OBSTACLE_SLOTS * OBSTACLE_SLOT_LEN;
/// Proprioception block in the teacher state.
pub const TEACHER_PROPRIO: Range<usize> = TEACHER_OBSTACLES.end..TEACHER_OBSTACLES.end + PROPRIO_LEN;
/// Floats of the teacher state.
pub const TEACHER_LEN: usize = TEACHER_PROPRIO.end;

/// What the proprioception block is computed from.
#[derive(Debug, Clone, Copy)]
pub struct ProprioInputs<'a> {
    /// World-from-body rotation of the tracker.
    pub world_from_body: &'a Mat3,
    /// Tracker velocity, world frame.
    pub velocity: &'a Vec3,
    /// Target centre minus tracker position, world frame.
    pub target_offset: &'a Vec3,
    /// Target velocity minus tracker velocity, world frame.
    pub target_velocity: &'a Vec3,
}

/// Writes the proprioception block into `out` ([`PROPRIO_LEN`] long).
pub fn write_proprio(inputs: &ProprioInputs<'_>, out: &mut [f32]) {
    let to_body = |v: &Vec3| inputs.world_from_body.tr_mul(v);
    write_vec(&to_body(inputs.velocity), &mut out[PROPRIO_VELOCITY]);
    for (o, r) in out[PROPRIO_ATTITUDE].iter_mut().zip(inputs.world_from_body.transpose().iter()) {
        // nalgebra iterates column-major, so the transpose's order is the matrix's row-major order.
        *o = *r as f32;
    }
    write_vec(&to_body(inputs.target_offset), &mut out[PROPRIO_TARGET_POSITION]);
    write_vec(&to_body(inputs.target_velocity), &mut out[PROPRIO_TARGET_VELOCITY]);
}

/// Writes one obstacle slot: centre offset (world frame) rotated into the body frame, and radius.
pub fn write_obstacle_slot(world_from_body: &Mat3, centre_offset: &Vec3, radius: f64, out: &mut [f32]) {
    write_vec(&world_from_body.tr_mul(centre_offset), &mut out[0..3]);
    out[3] = radius as f32;
}

fn write_vec(v: &Vec3, out: &mut [f32]) {
    for (o, x) in out.iter_mut().zip(v.iter()) {
        *o = *x as f32;
    }
}
