//! The simulator's one family of math types.
//!
//! Physics, geometry and rewards use nalgebra in `f64` (Flightmare integrates in double precision,
//! and parry3d-f64 0.25 shares these types, so the reference renderer needs no conversion). Only
//! the fast depth renderer drops to `f32` internally, because the image it writes is `f32`.

/// Scalar of the physics and geometry.
pub type Real = f64;
/// A 3-vector in whatever frame its name says (`_world`, `_body`, `_cam`).
pub type Vec3 = nalgebra::Vector3<Real>;
/// A 4-vector: per-motor quantities in the order FR, BL, BR, FL.
pub type Vec4 = nalgebra::Vector4<Real>;
/// A 3 x 3 matrix: inertia tensors and rotation matrices.
pub type Mat3 = nalgebra::Matrix3<Real>;
/// A 4 x 4 matrix: the motor allocation matrix and its inverse.
pub type Mat4 = nalgebra::Matrix4<Real>;
/// A quaternion (w, x, y, z), not necessarily of unit norm inside an integration step.
pub type Quat = nalgebra::Quaternion<Real>;

/// The rotation matrix of a quaternion, assuming it is (close to) unit norm.
pub fn rotation_matrix(q: &Quat) -> Mat3 {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    Mat3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// The unit quaternion of a rotation by `yaw_rad` about world z.
pub fn yaw_quaternion(yaw_rad: Real) -> Quat {
    let half = 0.5 * yaw_rad;
    Quat::new(half.cos(), 0.0, 0.0, half.sin())
}

/// A 2-vector in the world's horizontal plane (x, y).
pub type Vec2 = nalgebra::Vector2<Real>;
