//! The reference depth renderer: one parry3d ray cast per pixel against every sphere and the
//! ground half-space. Slow and obviously right; the tests hold [`crate::Camera::render`] to it.

use parry3d_f64::math::{Isometry, Vector};
use parry3d_f64::query::{Ray, RayCast};
use parry3d_f64::shape::{Ball, HalfSpace};

use crate::camera::{Camera, CameraPose};
use crate::obstacles::Sphere;

/// Renders the same normalised image as [`Camera::render`], by ray casting with parry3d.
///
/// Rays are the pixel rays with unit camera-frame z, so parry's time of impact is the depth along
/// the optical axis. Solid shapes: a camera inside one reads the near limit, as the fast renderer.
pub fn render_parry(camera: &Camera, pose: &CameraPose, obstacles: &[Sphere], extra: &Sphere, out: &mut [f32]) {
    assert_eq!(out.len(), camera.pixels(), "depth buffer length");
    let ground = HalfSpace::new(Vector::z_axis());
    let max_toi = camera.max_range_m;
    for row in 0..camera.height {
        for column in 0..camera.width {
            let ray = Ray::new(pose.position.into(), pose.world_from_camera * camera.ray_cam(column, row));
            let mut depth = ground.cast_ray(&Isometry::identity(), &ray, max_toi, true).unwrap_or(f64::INFINITY);
            for sphere in obstacles.iter().chain(std::iter::once(extra)) {
                let ball = Ball::new(sphere.radius);
                if let Some(toi) = ball.cast_ray(
                    &Isometry::translation(sphere.centre.x, sphere.centre.y, sphere.centre.z),
                    &ray,
                    max_toi,
                    true,
                ) {
                    depth = depth.min(toi);
                }
            }
            out[row * camera.width + column] = camera.normalise(depth as f32);
        }
    }
}
