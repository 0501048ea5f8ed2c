//! Quadrotor rigid body, first-order motors and Flightmare's body-rate controller and mixer.
//!
//! One [`QuadrotorModel::step`] is one control step, computed as Flightmare's `Quadrotor::run`
//! computes it (the order the simulator's specification gives): the control period is cut into sub-steps as
//! Flightmare's loop cuts it, and each sub-step runs the rate controller on the current body rate,
//! clamps the desired motor speeds, lags the motors, mixes, and integrates with RK4 while the world
//! acceleration and the body torque found at the start of the sub-step are held constant. The
//! trajectories of `shared/sim/testdata/flightmare/`, written by Flightmare's own code, check it.

use crate::config::QuadrotorConfig;
use crate::math::{Mat3, Mat4, Quat, Real, Vec3, Vec4, rotation_matrix};

/// Floats per action: (f_T, w_x, w_y, w_z) in [-1, 1]. The one definition of the action's size;
/// the networks' heads, the wire layout and the batch buffers are all sized by it.
pub const ACTION_LEN: usize = 4;

/// One policy action, as [`QuadrotorModel::command_from_action`] reads it.
pub type Action = [f32; ACTION_LEN];

/// Derived quadrotor constants, computed once from a validated [`QuadrotorConfig`].
#[derive(Debug, Clone)]
pub struct QuadrotorModel {
    /// Sub-steps per control step.
    pub substeps: u32,
    /// Length of a full sub-step (the last one of a control step may be shorter).
    pub substep_s: Real,
    /// The sub-steps of one control step, in order.
    schedule: Vec<Substep>,
    /// Gravitational acceleration.
    pub gravity_m_s2: Real,
    /// Total mass.
    pub mass_kg: Real,
    inertia: Vec3,
    inertia_inv: Vec3,
    /// Maps motor thrusts (FR, BL, BR, FL) to [collective force, torque x, y, z].
    pub allocation: Mat4,
    allocation_inv: Mat4,
    motor_speed_min_rad_s: Real,
    motor_speed_max_rad_s: Real,
    thrust_coefficient: Real,
    /// Largest thrust of one rotor.
    pub rotor_thrust_max_n: Real,
    /// Largest mass-normalised collective thrust, 4 T_max / m.
    pub collective_max_m_s2: Real,
    body_rate_max: Vec3,
    rate_gain: Vec3,
    /// Motor speed at which the four rotors together balance gravity.
    pub hover_motor_speed_rad_s: Real,
    /// Collision sphere radius.
    pub collision_radius_m: Real,
}

/// The full quadrotor state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadState {
    /// Position of the centre of mass in the world frame.
    pub position: Vec3,
    /// Attitude, body to world, (w, x, y, z); unit norm after every control step.
    pub attitude: Quat,
    /// Linear velocity in the world frame.
    pub velocity: Vec3,
    /// Angular velocity in the body frame.
    pub body_rate: Vec3,
    /// Motor speeds, FR, BL, BR, FL.
    pub motor_speed: Vec4,
}

/// A low-level command: what the body-rate controller is asked to track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Mass-normalised collective thrust.
    pub collective_m_s2: Real,
    /// Body rates about x, y, z.
    pub body_rate_rad_s: Vec3,
}

/// One integration sub-step: its length and the motors' first-order decay over it.
#[derive(Debug, Clone, Copy)]
struct Substep {
    length_s: Real,
    motor_decay: Real,
}

/// Time derivative of the rigid-body part of the state.
struct Derivative {
    velocity: Vec3,
    attitude: Quat,
    acceleration: Vec3,
    angular_acceleration: Vec3,
}

impl QuadrotorModel {
    /// Derives the constants; `config` must have been validated.
    pub fn new(config: &QuadrotorConfig) -> QuadrotorModel {
        // Flightmare's loop: full sub-steps while time remains, the last one what is left (in
        // floating point, so 0.02 s in 2.5 ms steps ends with one of 2.4999999999999988 ms).
        let mut schedule = Vec::new();
        let mut remaining = config.control_dt_s;
        while remaining > 0.0 {
            let length_s = remaining.min(config.max_substep_s);
            schedule.push(Substep { length_s, motor_decay: (-length_s / config.motor_time_constant_s).exp() });
            remaining -= length_s;
        }
        let [fr, bl, br, fl] = config.rotor_xy_m;
        let k = config.yaw_torque_per_thrust_m;
        #[rustfmt::skip]
        let allocation = Mat4::new(
            1.0, 1.0, 1.0, 1.0,
            fr[1], bl[1], br[1], fl[1],
            -fr[0], -bl[0], -br[0], -fl[0],
            -k, -k, k, k,
        );
        // A validated config with a singular mixer (all rotors on a line) cannot fly; the pseudo
        // inverse keeps the model defined rather than panicking.
        let allocation_inv =
            allocation.try_inverse().unwrap_or_else(|| allocation.pseudo_inverse(1e-12).unwrap_or(Mat4::zeros()));
        let inertia = Vec3::from(config.inertia_kg_m2);
        let rotor_thrust_max_n = config.thrust_coefficient_n_s2 * config.motor_speed_max_rad_s.powi(2);
        let hover_thrust = config.mass_kg * config.gravity_m_s2 / 4.0;
        QuadrotorModel {
            substeps: schedule.len() as u32,
            substep_s: config.max_substep_s.min(config.control_dt_s),
            schedule,
            gravity_m_s2: config.gravity_m_s2,
            mass_kg: config.mass_kg,
            inertia,
            inertia_inv: inertia.map(|j| 1.0 / j),
            allocation,
            allocation_inv,
            motor_speed_min_rad_s: config.motor_speed_min_rad_s,
            motor_speed_max_rad_s: config.motor_speed_max_rad_s,
            thrust_coefficient: config.thrust_coefficient_n_s2,
            rotor_thrust_max_n,
            collective_max_m_s2: 4.0 * rotor_thrust_max_n / config.mass_kg,
            body_rate_max: Vec3::from(config.body_rate_max_rad_s),
            rate_gain: Vec3::from(config.rate_gain_per_s),
            hover_motor_speed_rad_s: (hover_thrust / config.thrust_coefficient_n_s2).sqrt(),
            collision_radius_m: config.collision_radius_m,
        }
    }

    /// A state at rest at `position` with yaw `yaw_rad`, motors at hover speed or stopped.
    pub fn hovering(&self, position: Vec3, yaw_rad: Real, motors_at_hover: bool) -> QuadState {
        let speed = if motors_at_hover { self.hover_motor_speed_rad_s } else { 0.0 };
        QuadState {
            position,
            attitude: crate::math::yaw_quaternion(yaw_rad),
            velocity: Vec3::zeros(),
            body_rate: Vec3::zeros(),
            motor_speed: Vec4::repeat(speed),
        }
    }

    /// Maps a policy action in [-1, 1]^4, (f_T, w_x, w_y, w_z), to a command as Flightmare's
    /// `VisionEnv` does: the thrust's mean and scale are both half the largest collective thrust,
    /// the rates scale with their limits.
    ///
    /// Components outside the box are clamped (the command's clamps would give the same); a
    /// non-finite component counts as 0, so a diverged policy cannot poison the physics with NaN.
    pub fn command_from_action(&self, action: &Action) -> Command {
        let a = action.map(|x| if x.is_finite() { x.clamp(-1.0, 1.0) as Real } else { 0.0 });
        let half = self.collective_max_m_s2 / 2.0;
        Command {
            collective_m_s2: a[0] * half + half,
            body_rate_rad_s: Vec3::new(a[1], a[2], a[3]).component_mul(&self.body_rate_max),
        }
    }

    /// The command of an episode's first step when actions act one step late: no thrust, no rate
    /// (`VisionEnv` holds a zero action before the first one arrives).
    pub fn zero_command(&self) -> Command {
        Command { collective_m_s2: 0.0, body_rate_rad_s: Vec3::zeros() }
    }

    /// The action that commands `collective_m_s2` and zero body rates (the inverse map of thrust).
    pub fn action_for_collective(&self, collective_m_s2: Real) -> f32 {
        (2.0 * collective_m_s2 / self.collective_max_m_s2 - 1.0) as f32
    }

    /// The action that hovers: gravity's collective thrust and no body rate. The policies' mean
    /// starts there, so early episodes last long enough to learn from.
    pub fn hover_action(&self) -> Action {
        [self.action_for_collective(self.gravity_m_s2), 0.0, 0.0, 0.0]
    }

    /// The body-rate controller and mixer: desired per-motor thrusts for the current body rate.
    pub fn desired_motor_thrusts(&self, body_rate: &Vec3, command: &Command) -> Vec4 {
        let collective = command.collective_m_s2.clamp(0.0, self.collective_max_m_s2);
        let rate_cmd = command.body_rate_rad_s.zip_map(&self.body_rate_max, |w, m| w.clamp(-m, m));
        let j_omega = self.inertia.component_mul(body_rate);
        let torque = self.inertia.component_mul(&self.rate_gain).component_mul(&(rate_cmd - body_rate))
            + body_rate.cross(&j_omega);
        let wrench = Vec4::new(self.mass_kg * collective, torque.x, torque.y, torque.z);
        (self.allocation_inv * wrench).map(|t| t.clamp(0.0, self.rotor_thrust_max_n))
    }

    /// Advances one control step: the sub-steps of the schedule, then renormalises the attitude.
    pub fn step(&self, state: &mut QuadState, command: &Command) {
        for substep in &self.schedule {
            self.advance(state, command, substep);
        }
        state.attitude = state.attitude.normalize();
    }

    /// One full-length sub-step, as [`QuadrotorModel::step`] runs them (for benchmarks and tests).
    pub fn substep(&self, state: &mut QuadState, command: &Command) {
        self.advance(state, command, &self.schedule[0]);
    }

    /// One sub-step: controller at the current body rate, clamped desired motor speeds, motor lag,
    /// mixer, then RK4 with the world acceleration and body torque of the sub-step's start.
    fn advance(&self, state: &mut QuadState, command: &Command, substep: &Substep) {
        let thrust_desired = self.desired_motor_thrusts(&state.body_rate, command);
        let (c, k1) = (substep.motor_decay, self.thrust_coefficient);
        let (lo, hi) = (self.motor_speed_min_rad_s, self.motor_speed_max_rad_s);
        // Flightmare inverts its thrust polynomial (k1 w^2 + 0 w + 0) by the quadratic formula;
        // written the same way, the speeds agree to the last bit.
        let inverse_scale = 1.0 / (2.0 * k1);
        state.motor_speed = state.motor_speed.zip_map(&thrust_desired, |speed, thrust| {
            let desired = ((4.0 * k1) * thrust).sqrt() * inverse_scale;
            c * speed + (1.0 - c) * desired.clamp(lo, hi)
        });
        let thrust = state.motor_speed.map(|w| (w * w * k1).clamp(0.0, self.rotor_thrust_max_n));
        let wrench = self.allocation * thrust;
        let acceleration = rotate(&state.attitude, &Vec3::new(0.0, 0.0, wrench.x)) / self.mass_kg
            - Vec3::new(0.0, 0.0, self.gravity_m_s2);
        let torque = Vec3::new(wrench.y, wrench.z, wrench.w);
        self.integrate_rk4(state, &acceleration, &torque, substep.length_s);
    }

    fn derivative(
        &self,
        attitude: &Quat,
        velocity: &Vec3,
        body_rate: &Vec3,
        acceleration: &Vec3,
        torque: &Vec3,
    ) -> Derivative {
        let j_omega = self.inertia.component_mul(body_rate);
        let angular_acceleration = self.inertia_inv.component_mul(&(torque - body_rate.cross(&j_omega)));
        let omega = Quat::new(0.0, body_rate.x, body_rate.y, body_rate.z);
        Derivative {
            velocity: *velocity,
            attitude: (attitude * omega) * 0.5,
            acceleration: *acceleration,
            angular_acceleration,
        }
    }

    fn integrate_rk4(&self, s: &mut QuadState, acceleration: &Vec3, torque: &Vec3, h: Real) {
        let k1 = self.derivative(&s.attitude, &s.velocity, &s.body_rate, acceleration, torque);
        let stage = |k: &Derivative, f: Real| {
            (
                s.attitude + k.attitude * (h * f),
                s.velocity + k.acceleration * (h * f),
                s.body_rate + k.angular_acceleration * (h * f),
            )
        };
        let (q2, v2, w2) = stage(&k1, 0.5);
        let k2 = self.derivative(&q2, &v2, &w2, acceleration, torque);
        let (q3, v3, w3) = stage(&k2, 0.5);
        let k3 = self.derivative(&q3, &v3, &w3, acceleration, torque);
        let (q4, v4, w4) = stage(&k3, 1.0);
        let k4 = self.derivative(&q4, &v4, &w4, acceleration, torque);
        let sixth = h / 6.0;
        s.position += (k1.velocity + (k2.velocity + k3.velocity) * 2.0 + k4.velocity) * sixth;
        s.attitude += (k1.attitude + (k2.attitude + k3.attitude) * 2.0 + k4.attitude) * sixth;
        s.velocity += (k1.acceleration + (k2.acceleration + k3.acceleration) * 2.0 + k4.acceleration) * sixth;
        s.body_rate += (k1.angular_acceleration
            + (k2.angular_acceleration + k3.angular_acceleration) * 2.0
            + k4.angular_acceleration)
            * sixth;
    }
}

/// Rotates `v` by the quaternion `q` as Eigen's `Quaternion * Vector3` does (Flightmare's
/// `state_.q() * force`), on the raw quaternion of the sub-step's start.
fn rotate(q: &Quat, v: &Vec3) -> Vec3 {
    let u = Vec3::new(q.i, q.j, q.k);
    let uv = u.cross(v) * 2.0;
    v + uv * q.w + u.cross(&uv)
}

impl QuadState {
    /// Rotation matrix of the attitude, body to world.
    pub fn rotation(&self) -> Mat3 {
        rotation_matrix(&self.attitude)
    }
}
