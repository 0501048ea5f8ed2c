//! The batched environment: buffers, auto-reset, final observations, and a seeded random driver
//! the determinism tests share.

use crate::obs::{PROPRIO_LEN, TEACHER_LEN, TEACHER_PROPRIO};
use crate::{ObsBuffers, OwnedBuffers, SimConfig, SimModel, VecEnv};

use super::default_model;

/// Steps `envs` with `actions` into `buffers`.
fn step_into(buffers: &mut OwnedBuffers, envs: &mut VecEnv, actions: &[f32]) -> Result<(), crate::BufferError> {
    envs.step(actions, buffers.step_buffers())
}

/// Folds the bits of every output into `hash` (FNV-1a over 32-bit words).
fn digest(b: &OwnedBuffers, hash: &mut u64) {
    let floats = [&b.teacher, &b.proprio, &b.depth, &b.final_teacher, &b.final_proprio, &b.final_depth, &b.reward];
    let words = floats.iter().flat_map(|v| v.iter().map(|x| x.to_bits()));
    let flags = b.terminated.iter().chain(&b.truncated).map(|&f| f as u32);
    for word in words.chain(flags) {
        *hash = (*hash ^ word as u64).wrapping_mul(0x100_0000_01b3);
    }
}
/// What a seeded random run produced, reduced to per-step digests.
#[derive(Debug, PartialEq)]
pub struct Batch {
    pub digests: Vec<u64>,
    pub episodes_ended: usize,
}

impl Batch {
    pub fn bitwise_eq(&self, other: &Batch) -> bool {
        self == other
    }
}

/// Steps `n` environments for `steps` steps with seeded random actions around hover.
pub fn run_random(n: usize, steps: usize, seed: u64, student: bool) -> Batch {
    use rand::{Rng, SeedableRng};
    let model = default_model();
    let hover = model.quadrotor.action_for_collective(model.quadrotor.gravity_m_s2);
    let mut envs = VecEnv::new(model, n, seed);
    let mut buffers = OwnedBuffers::new(&envs, true, student);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut actions = vec![0.0f32; n * 4];
    let (mut digests, mut episodes_ended) = (Vec::new(), 0);
    for _ in 0..steps {
        for a in actions.chunks_exact_mut(4) {
            a[0] = hover + rng.random_range(-0.15..0.15);
            for r in &mut a[1..] {
                *r = rng.random_range(-0.3..0.3);
            }
        }
        step_into(&mut buffers, &mut envs, &actions).unwrap();
        let mut hash = 0xcbf2_9ce4_8422_2325;
        digest(&buffers, &mut hash);
        digests.push(hash);
        episodes_ended += buffers.terminated.iter().chain(&buffers.truncated).filter(|&&f| f == 1).count();
    }
    Batch { digests, episodes_ended }
}

#[test]
fn truncation_at_the_time_limit_resets_and_keeps_the_final_observation() {
    let mut config = SimConfig::default();
    config.episode.max_steps = 5;
    let model = SimModel::new(config).unwrap();
    let hover = model.quadrotor.action_for_collective(model.quadrotor.gravity_m_s2);
    let n = 3;
    let mut envs = VecEnv::new(model, n, 1);
    let mut buffers = OwnedBuffers::new(&envs, true, true);
    let actions: Vec<f32> = (0..n).flat_map(|_| [hover, 0.0, 0.0, 0.0]).collect();
    for step in 1..=5 {
        step_into(&mut buffers, &mut envs, &actions).unwrap();
        assert_eq!(buffers.terminated, vec![0; n], "step {step}: hovering near the target ends nothing");
        assert_eq!(buffers.truncated, vec![(step == 5) as u8; n], "step {step}");
    }
    for (i, env) in envs.envs().iter().enumerate() {
        assert_eq!(env.episode, 1, "env {i} started its second episode");
        assert_eq!(env.step_count, 0);
        let teacher = &buffers.teacher[i * TEACHER_LEN..(i + 1) * TEACHER_LEN];
        let final_teacher = &buffers.final_teacher[i * TEACHER_LEN..(i + 1) * TEACHER_LEN];
        assert_ne!(teacher, final_teacher, "env {i}: the final observation is the old episode's");
        // The teacher state ends with the proprioception block.
        assert_eq!(&teacher[TEACHER_PROPRIO], &buffers.proprio[i * PROPRIO_LEN..(i + 1) * PROPRIO_LEN]);
    }
}

#[test]
fn leaving_the_distance_band_terminates_with_the_penalty() {
    let model = default_model();
    let n = 2;
    let mut envs = VecEnv::new(model, n, 3);
    let mut buffers = OwnedBuffers::new(&envs, true, false);
    // Full thrust, no rotation: the tracker climbs away from the target until it is 4 m off.
    let actions = vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
    let mut ended = [false; 2];
    for _ in 0..200 {
        step_into(&mut buffers, &mut envs, &actions).unwrap();
        for (i, ended) in ended.iter_mut().enumerate() {
            if buffers.terminated[i] == 1 && !*ended {
                *ended = true;
                assert_eq!(buffers.reward_terms[i].safe_distance, -10.0);
                assert!(buffers.reward[i] <= -10.0);
                assert_eq!(buffers.truncated[i], 0);
            }
        }
    }
    assert_eq!(ended, [true, true]);
}

#[test]
fn wrong_buffer_sizes_are_named() {
    let model = default_model();
    let mut envs = VecEnv::new(model, 2, 0);
    let mut buffers = OwnedBuffers::new(&envs, true, false);
    let err = step_into(&mut buffers, &mut envs, &[0.0; 7]).unwrap_err();
    assert_eq!(err.to_string(), "buffer `actions` holds 7 elements; expected 8");
    buffers.reward.pop();
    let err = step_into(&mut buffers, &mut envs, &[0.0; 8]).unwrap_err();
    assert_eq!(err.buffer, "reward");
    buffers.reward.push(0.0);
    buffers.depth = vec![0.0; 5];
    let err = step_into(&mut buffers, &mut envs, &[0.0; 8]).unwrap_err();
    assert_eq!(err.to_string(), format!("buffer `obs.depth` holds 5 elements; expected 0 or {}", 2 * 64 * 48));
}

#[test]
fn with_no_obstacles_every_teacher_slot_is_zeros() {
    let mut config = SimConfig::default();
    config.obstacles.count = 0;
    let envs = VecEnv::new(SimModel::new(config).unwrap(), 1, 9);
    let mut teacher = vec![1.0; TEACHER_LEN];
    envs.observe(ObsBuffers { teacher: &mut teacher, proprio: &mut [], depth: &mut [] }).unwrap();
    assert!(teacher[..32].iter().all(|&x| x == 0.0));
}

#[test]
fn teacher_obstacle_slots_are_nearest_first_and_padded() {
    let mut config = SimConfig::default();
    config.obstacles.count = 3;
    let model = SimModel::new(config).unwrap();
    let envs = VecEnv::new(model.clone(), 1, 9);
    let mut teacher = vec![1.0; TEACHER_LEN];
    envs.observe(ObsBuffers { teacher: &mut teacher, proprio: &mut [], depth: &mut [] }).unwrap();
    let surface = |slot: &[f32]| (slot[0].powi(2) + slot[1].powi(2) + slot[2].powi(2)).sqrt() - slot[3];
    let slots: Vec<&[f32]> = teacher[..32].chunks(4).collect();
    assert!(surface(slots[0]) <= surface(slots[1]) && surface(slots[1]) <= surface(slots[2]));
    assert!(slots[..3].iter().all(|s| s[3] > 0.0));
    // The slots beyond the obstacles there are repeat the farthest of them, rather than read as
    // an obstacle of radius 0 at the tracker's own position.
    assert!(slots[3..].iter().all(|s| s == &slots[2]), "empty slots repeat the last: {slots:?}");
    // Body-frame offsets preserve distances: the nearest slot matches the world geometry.
    let env = &envs.envs()[0];
    let nearest =
        env.obstacles.iter().map(|s| (s.centre - env.quad.position).norm() - s.radius).fold(f64::INFINITY, f64::min);
    assert!((surface(slots[0]) as f64 - nearest).abs() < 1e-4);
}

#[test]
fn an_obstacle_beyond_the_slots_range_reads_at_the_range_in_its_own_direction() {
    let slots = |range: Option<f64>| {
        let mut config = SimConfig::default();
        config.obstacles.count = 3;
        config.state.obstacle_range_m = range;
        let envs = VecEnv::new(SimModel::new(config).unwrap(), 1, 9);
        let mut teacher = vec![1.0; TEACHER_LEN];
        envs.observe(ObsBuffers { teacher: &mut teacher, proprio: &mut [], depth: &mut [] }).unwrap();
        teacher[..32].chunks(4).map(|s| s.to_vec()).collect::<Vec<_>>()
    };
    let (free, bounded) = (slots(None), slots(Some(4.0)));
    let norm = |s: &[f32]| (s[0].powi(2) + s[1].powi(2) + s[2].powi(2)).sqrt();
    assert!(free.iter().any(|s| norm(s) > 4.0), "some obstacle is beyond 4 m: {free:?}");
    for (free, bounded) in free.iter().zip(&bounded) {
        assert_eq!(free[3], bounded[3], "the radius is the obstacle's own");
        if norm(free) <= 4.0 {
            assert_eq!(free, bounded);
        } else {
            assert!((norm(bounded) - 4.0).abs() < 1e-5, "{bounded:?}");
            let along = (0..3).map(|k| free[k] * bounded[k]).sum::<f32>() / (norm(free) * norm(bounded));
            assert!((along - 1.0).abs() < 1e-5, "the same direction: {free:?} against {bounded:?}");
        }
    }
    for bad in ["0.0", "-1.0", "inf"] {
        let error = <SimConfig as crate::TomlConfig>::from_toml_str(&format!("[state]\nobstacle_range_m = {bad}"));
        assert!(error.unwrap_err().to_string().contains("state.obstacle_range_m"), "{bad}");
    }
}
