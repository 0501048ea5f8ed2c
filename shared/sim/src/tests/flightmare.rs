//! The quadrotor against Flightmare itself: trajectories written by Flightmare's own dynamics,
//! body-rate controller and RK4 integrator (`tools/flightmare-reference/`, Flightmare's vision
//! config), replayed through quadtrack's model, step by step, directly and through the env.

use std::path::PathBuf;

use crate::env::Env;
use crate::math::{Quat, Vec3, Vec4};
use crate::quadrotor::{Command, QuadState};
use crate::{SimConfig, SimModel};

/// Largest position error allowed at any step.
const POSITION_TOLERANCE_M: f64 = 1e-6;
/// Largest attitude error allowed at any step.
const ATTITUDE_TOLERANCE_DEG: f64 = 1e-5;

const SEQUENCES: [&str; 6] = ["hover", "climb", "roll", "pitch-yaw", "saturation", "random"];

/// How the file's inputs reach the quadrotor.
#[derive(Clone, Copy, Debug)]
enum Path {
    /// Commands (collective thrust, body rates) straight to the model.
    Command,
    /// Normalised actions through the env, applied at once or one step late.
    Env { one_step_late: bool },
}

impl Path {
    fn suffix(self) -> &'static str {
        match self {
            Path::Command => "command",
            Path::Env { one_step_late: false } => "env",
            Path::Env { one_step_late: true } => "env-delayed",
        }
    }
}

/// One row of a reference file: the input that led to this state, and the state.
struct Row {
    input: [f64; 4],
    state: QuadState,
}

fn reference(sequence: &str, path: Path) -> Vec<Row> {
    let file: PathBuf =
        [env!("CARGO_MANIFEST_DIR"), "testdata", "flightmare", &format!("{sequence}-{}.csv", path.suffix())]
            .iter()
            .collect();
    let text = std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    text.lines()
        .skip(1)
        .map(|line| {
            let x: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
            assert_eq!(x.len(), 23, "{}: {line}", file.display());
            Row {
                input: [x[2], x[3], x[4], x[5]],
                state: QuadState {
                    position: Vec3::new(x[6], x[7], x[8]),
                    attitude: Quat::new(x[9], x[10], x[11], x[12]),
                    velocity: Vec3::new(x[13], x[14], x[15]),
                    body_rate: Vec3::new(x[16], x[17], x[18]),
                    motor_speed: Vec4::new(x[19], x[20], x[21], x[22]),
                },
            }
        })
        .collect()
}

/// Flightmare's vision config: quadtrack's defaults, with Flightmare's gravity and motors that
/// start at rest.
fn flightmare_model(one_step_late: bool) -> SimModel {
    let mut config = SimConfig::default();
    config.quadrotor.gravity_m_s2 = 9.8066;
    config.quadrotor.spawn_motors_at_hover = false;
    config.quadrotor.action_one_step_late = one_step_late;
    SimModel::new(config).unwrap()
}

/// The angle between two attitudes, in degrees (well conditioned near zero).
fn attitude_error_deg(a: &Quat, b: &Quat) -> f64 {
    let d = a.conjugate() * b;
    2.0 * Vec3::new(d.i, d.j, d.k).norm().atan2(d.w.abs()).to_degrees()
}

/// Replays one file and returns the largest position and attitude errors over its steps.
fn replay(sequence: &str, path: Path) -> (f64, f64) {
    let rows = reference(sequence, path);
    assert_eq!(rows.len(), 251, "{sequence}-{}: 5 s of steps and the start", path.suffix());
    let model = flightmare_model(matches!(path, Path::Env { one_step_late: true }));
    let mut env = Env::new(&model, 0, 0);
    env.quad = rows[0].state;
    let (mut position, mut attitude) = (0.0f64, 0.0f64);
    for (step, row) in rows.iter().enumerate().skip(1) {
        match path {
            Path::Command => {
                let [c, wx, wy, wz] = row.input;
                let command = Command { collective_m_s2: c, body_rate_rad_s: Vec3::new(wx, wy, wz) };
                model.quadrotor.step(&mut env.quad, &command);
            }
            Path::Env { .. } => {
                env.step(&model, &row.input.map(|a| a as f32));
            }
        }
        let p = (env.quad.position - row.state.position).norm();
        let q = attitude_error_deg(&env.quad.attitude, &row.state.attitude);
        assert!(
            p <= POSITION_TOLERANCE_M && q <= ATTITUDE_TOLERANCE_DEG,
            "{sequence}-{}: step {step}: position off by {p:e} m, attitude by {q:e} deg",
            path.suffix()
        );
        (position, attitude) = (position.max(p), attitude.max(q));
    }
    (position, attitude)
}

#[test]
fn flightmare_trajectories_match_within_a_micrometre_and_1e5_degrees() {
    for sequence in SEQUENCES {
        for path in [Path::Command, Path::Env { one_step_late: false }, Path::Env { one_step_late: true }] {
            let (p, q) = replay(sequence, path);
            eprintln!("{sequence:>10}-{:<11} largest error {p:.1e} m, {q:.1e} deg", path.suffix());
        }
    }
}

#[test]
fn the_reference_trajectories_move() {
    // A replay that matches must match something: every sequence leaves its start, and the
    // delayed path differs from the immediate one.
    for sequence in SEQUENCES {
        let now = reference(sequence, Path::Env { one_step_late: false });
        let late = reference(sequence, Path::Env { one_step_late: true });
        let start = &now[0].state;
        assert!((now[250].state.position - start.position).norm() > 0.05, "{sequence} does not move");
        let apart = (now[250].state.position - late[250].state.position).norm();
        assert!(apart > 1e-4, "{sequence}: one step late ends {apart:e} m from at once");
    }
}

#[test]
fn every_episode_starts_with_the_zero_command_when_actions_act_late() {
    let model = flightmare_model(true);
    let mut env = Env::new(&model, 3, 1);
    let full = [1.0f32, 0.5, -0.5, 0.25];
    for episode in 0..2 {
        let mut expected = env.quad;
        model.quadrotor.step(&mut expected, &model.quadrotor.zero_command());
        env.step(&model, &full);
        assert_eq!(env.quad, expected, "episode {episode}: first step");
        // The second step applies the first step's action.
        let mut expected = env.quad;
        model.quadrotor.step(&mut expected, &model.quadrotor.command_from_action(&full));
        env.step(&model, &[-1.0; 4]);
        assert_eq!(env.quad, expected, "episode {episode}: second step");
        env.reset(&model);
    }
}
