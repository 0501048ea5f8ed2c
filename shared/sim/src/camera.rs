//! The body-fixed pinhole depth camera and its fast renderer.
//!
//! Camera frame: z along the optical axis (body x), x to the right (body -y), y down (body -z).
//! A pixel's ray is d = (x_n, y_n, 1) in that frame, so the ray parameter of a hit *is* its depth
//! along the optical axis. The renderer writes the ground plane for every pixel (one division
//! each), then visits, for each sphere in front of the camera and within range, only the pixels of
//! its exact screen-space bounding box, solving the ray-sphere quadratic there. Everything inside
//! runs in `f32` over per-row slices so the compiler vectorises it; no allocation.

use crate::config::CameraConfig;
use crate::math::{Mat3, Real, Vec3};
use crate::obstacles::Sphere;

/// Intrinsics and per-pixel tables, computed once from a validated [`CameraConfig`].
#[derive(Debug, Clone)]
pub struct Camera {
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Horizontal field of view α.
    pub hfov_rad: Real,
    /// Vertical field of view β = 2 atan(tan(α/2) H / W).
    pub vfov_rad: Real,
    /// Focal length in pixels (square pixels).
    pub focal_px: Real,
    /// Nearest measurable depth.
    pub min_range_m: Real,
    /// Farthest measurable depth: the normalising divisor.
    pub max_range_m: Real,
    /// x_n of each column's pixel centre.
    pub column_xn: Vec<f32>,
    /// y_n of each row's pixel centre.
    pub row_yn: Vec<f32>,
    /// 1 / |d|^2 of each pixel's ray, row-major.
    inv_ray_norm_sq: Vec<f32>,
}

/// Where the camera is: its optical centre and orientation in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Optical centre in the world frame.
    pub position: Vec3,
    /// Rotation taking camera-frame vectors to the world frame.
    pub world_from_camera: Mat3,
}

/// Rotation taking camera-frame vectors to the body frame: columns are the camera's x (right =
/// body -y), y (down = body -z) and z (forward = body x) axes.
pub fn body_from_camera() -> Mat3 {
    Mat3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
}

impl CameraPose {
    /// The pose of a camera at the body origin of a body at `position` with `world_from_body`.
    pub fn from_body(position: Vec3, world_from_body: &Mat3) -> CameraPose {
        CameraPose { position, world_from_camera: world_from_body * body_from_camera() }
    }

    /// A world point in the camera frame.
    pub fn to_camera(&self, point_world: &Vec3) -> Vec3 {
        self.world_from_camera.tr_mul(&(point_world - self.position))
    }
}

/// The horizontal angle γ = atan2(x_c, z_c) and vertical angle ψ = atan2(y_c, z_c) of a point in
/// the camera frame (paper Fig. 3); a point behind the camera has |γ| >= π/2.
pub fn view_angles(point_cam: &Vec3) -> (Real, Real) {
    (point_cam.x.atan2(point_cam.z), point_cam.y.atan2(point_cam.z))
}

impl Camera {
    /// Derives the intrinsics and tables; `config` must have been validated.
    pub fn new(config: &CameraConfig) -> Camera {
        let (width, height) = (config.width_px as usize, config.height_px as usize);
        let hfov_rad = config.hfov_deg.to_radians();
        let half_tan = (0.5 * hfov_rad).tan();
        let focal_px = 0.5 * width as Real / half_tan;
        let vfov_rad = 2.0 * (half_tan * height as Real / width as Real).atan();
        let column_xn: Vec<f32> =
            (0..width).map(|i| ((i as Real + 0.5 - 0.5 * width as Real) / focal_px) as f32).collect();
        let row_yn: Vec<f32> =
            (0..height).map(|j| ((j as Real + 0.5 - 0.5 * height as Real) / focal_px) as f32).collect();
        let inv_ray_norm_sq =
            row_yn.iter().flat_map(|&y| column_xn.iter().map(move |&x| 1.0 / (x * x + y * y + 1.0))).collect();
        Camera {
            width,
            height,
            hfov_rad,
            vfov_rad,
            focal_px,
            min_range_m: config.min_range_m,
            max_range_m: config.max_range_m,
            column_xn,
            row_yn,
            inv_ray_norm_sq,
        }
    }

    /// Pixels per image.
    pub fn pixels(&self) -> usize {
        self.width * self.height
    }

    /// The ray of pixel (column, row) in the camera frame, with unit z so its parameter is depth.
    pub fn ray_cam(&self, column: usize, row: usize) -> Vec3 {
        Vec3::new(self.column_xn[column] as Real, self.row_yn[row] as Real, 1.0)
    }

    /// Turns a raw depth (ray parameter, `INFINITY` for no hit) into the image's normalised value.
    pub fn normalise(&self, depth_m: f32) -> f32 {
        depth_m.clamp(self.min_range_m as f32, self.max_range_m as f32) / self.max_range_m as f32
    }

    /// Renders the normalised depth image of the ground, `obstacles` and `extra` (the target) into
    /// `out`, row-major, `width * height` long.
    ///
    /// # Panics
    /// If `out` has the wrong length; callers size it from [`Camera::pixels`].
    pub fn render(&self, pose: &CameraPose, obstacles: &[Sphere], extra: &Sphere, out: &mut [f32]) {
        assert_eq!(out.len(), self.pixels(), "depth buffer length");
        self.render_ground(pose, out);
        for sphere in obstacles.iter().chain(std::iter::once(extra)) {
            self.render_sphere(pose, sphere, out);
        }
        let (lo, hi, scale) = (self.min_range_m as f32, self.max_range_m as f32, 1.0 / self.max_range_m as f32);
        for depth in out.iter_mut() {
            *depth = depth.clamp(lo, hi) * scale;
        }
    }

    /// Ground plane z = 0: t = -p_z / (R d)_z where the ray points down, else no hit.
    fn render_ground(&self, pose: &CameraPose, out: &mut [f32]) {
        let r = &pose.world_from_camera;
        let (g0, g1, g2) = (r[(2, 0)] as f32, r[(2, 1)] as f32, r[(2, 2)] as f32);
        let height = pose.position.z as f32;
        for (row, &yn) in out.chunks_exact_mut(self.width).zip(&self.row_yn) {
            let base = g1 * yn + g2;
            for (depth, &xn) in row.iter_mut().zip(&self.column_xn) {
                let down = g0 * xn + base;
                let t = -height / down;
                *depth = if down < 0.0 && t >= 0.0 { t } else { f32::INFINITY };
            }
        }
    }

    /// One sphere, over the pixels of its screen-space bounding box only.
    fn render_sphere(&self, pose: &CameraPose, sphere: &Sphere, out: &mut [f32]) {
        let c = pose.to_camera(&sphere.centre);
        let r = sphere.radius;
        let c_norm_sq = c.norm_squared();
        if c.z + r <= 0.0 || c.z - r > self.max_range_m {
            return;
        }
        if c_norm_sq <= r * r {
            // The camera is inside the sphere (a collision): everything is at the near limit.
            out.fill(0.0);
            return;
        }
        let (columns, rows) = match (self.bounds(c.x, c.z, r, &self.column_xn), self.bounds(c.y, c.z, r, &self.row_yn))
        {
            (Some(cols), Some(rows)) => (cols, rows),
            _ => return,
        };
        let (cx, cy, cz) = (c.x as f32, c.y as f32, c.z as f32);
        let cc = (c_norm_sq - r * r) as f32;
        for row in rows {
            let yn = self.row_yn[row];
            let start = row * self.width;
            let pixels = &mut out[start + columns.start..start + columns.end];
            let inv_norms = &self.inv_ray_norm_sq[start + columns.start..start + columns.end];
            let xns = &self.column_xn[columns.clone()];
            let by = yn * cy + cz;
            let yn_sq_plus_one = yn * yn + 1.0;
            for ((depth, &xn), &inv_a) in pixels.iter_mut().zip(xns).zip(inv_norms) {
                // Nearest root of |t d - c|^2 = r^2 with b = d.c and a = |d|^2. With the camera
                // outside the sphere both roots share a sign, so t >= 0 rejects hits behind it.
                let b = xn * cx + by;
                let disc = b * b - (xn * xn + yn_sq_plus_one) * cc;
                let t = (b - disc.max(0.0).sqrt()) * inv_a;
                // Every pixel is written with the nearer of its depth and the hit (infinitely far
                // for a miss): a store only where the sphere is hit compiles to a masked store,
                // which AMD's cores take tens of cycles for (Intel's one or two).
                let hit = if (disc >= 0.0) & (t >= 0.0) { t } else { f32::INFINITY };
                *depth = depth.min(hit);
            }
        }
    }

    /// The index range of pixel centres (in `centres`, the x_n or y_n of each column or row)
    /// that the sphere's projection can cover along one image axis, from the tangents through the
    /// optical centre in the plane of that axis; `None` when it covers none.
    fn bounds(&self, lateral: Real, depth: Real, r: Real, centres: &[f32]) -> Option<std::ops::Range<usize>> {
        let n = centres.len();
        let (lo, hi) = if depth > r {
            // Slopes k = lateral/depth of the two tangents: roots of
            // k^2 (z^2 - r^2) - 2 k x z + x^2 - r^2 = 0.
            let denom = depth * depth - r * r;
            let root = r * (lateral * lateral + denom).sqrt();
            ((lateral * depth - root) / denom, (lateral * depth + root) / denom)
        } else {
            // The sphere reaches behind the image plane, so its projection is unbounded.
            (Real::NEG_INFINITY, Real::INFINITY)
        };
        // One pixel of slack on each side covers rounding; the per-pixel test is exact anyway.
        let slack = 1.0 / self.focal_px;
        let first = centres.partition_point(|&x| (x as Real) < lo - slack);
        let end = centres.partition_point(|&x| (x as Real) <= hi + slack);
        (first < end && first < n).then_some(first..end)
    }
}
