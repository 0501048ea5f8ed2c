//! Evaluation of a trained teacher: complete episodes on fresh seeds, with the mean action or
//! sampled ones, and how they ended.

use burn::module::Module;
use burn::tensor::Device;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use shared::nets::{ACTION_DIM, MlpActorCritic};
use shared::obs::TEACHER_LEN;
use shared::{ObsBuffers, RewardTerms, SimConfig, SimModel, StepBuffers, VecEnv};

use crate::normalize::RunningMeanStd;
use crate::policy::sample;
use crate::train::{TrainError, tensor2, to_vec};

/// What an evaluation found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    /// Episodes completed.
    pub episodes: usize,
    /// Mean undiscounted return.
    pub mean_return: f64,
    /// Standard deviation of the return.
    pub std_return: f64,
    /// Mean episode length in control steps.
    pub mean_length: f64,
    /// Fraction of episodes that reached the time limit.
    pub truncated_fraction: f64,
    /// Fraction that ended in a collision.
    pub collision_fraction: f64,
    /// Fraction that ended by leaving the distance band.
    pub distance_fraction: f64,
    /// Fraction of steps with the line of sight occluded.
    pub occluded_step_fraction: f64,
}

/// Runs `episodes` episodes of the teacher in `envs` parallel environments seeded from `seed`.
pub fn evaluate_teacher(
    sim: &SimConfig,
    model: &MlpActorCritic,
    obs_rms: Option<&RunningMeanStd>,
    episodes: usize,
    envs: usize,
    deterministic: bool,
    seed: u64,
) -> Result<EvalReport, TrainError> {
    let policy = model.valid();
    let plain = Device::flex();
    let log_std = to_vec(policy.log_std.val());
    let mut batch = VecEnv::new(SimModel::new(sim.clone())?, envs, seed);
    let mut rng = Pcg64::seed_from_u64(seed);
    let (mut raw, mut norm) = (vec![0.0f32; envs * TEACHER_LEN], vec![0.0f32; envs * TEACHER_LEN]);
    let (mut reward, mut terms) = (vec![0.0f32; envs], vec![RewardTerms::default(); envs]);
    let (mut terminated, mut truncated) = (vec![0u8; envs], vec![0u8; envs]);
    let (mut actions, mut logp) = (vec![0.0f32; envs * ACTION_DIM], vec![0.0f32; envs]);
    let (mut returns, mut lengths) = (vec![0.0f64; envs], vec![0usize; envs]);
    let mut done: Vec<(f64, usize)> = Vec::new();
    let (mut truncations, mut collisions, mut distance, mut occluded, mut steps) = (0, 0, 0, 0usize, 0usize);
    batch.observe(ObsBuffers { teacher: &mut raw, proprio: &mut [], depth: &mut [] })?;
    while done.len() < episodes {
        match obs_rms {
            Some(rms) => rms.normalise(&raw, &mut norm),
            None => norm.copy_from_slice(&raw),
        }
        let means = to_vec(policy.forward(tensor2(norm.clone(), TEACHER_LEN, &plain)).mean);
        if deterministic {
            actions.copy_from_slice(&means);
        } else {
            sample(&means, &log_std, &mut rng, &mut actions, &mut logp);
        }
        batch.step(
            &actions,
            StepBuffers {
                obs: ObsBuffers { teacher: &mut raw, proprio: &mut [], depth: &mut [] },
                final_obs: ObsBuffers { teacher: &mut [], proprio: &mut [], depth: &mut [] },
                reward: &mut reward,
                reward_terms: &mut terms,
                terminated: &mut terminated,
                truncated: &mut truncated,
            },
        )?;
        for e in 0..envs {
            returns[e] += reward[e] as f64;
            lengths[e] += 1;
            steps += 1;
            occluded += (terms[e].occlusion < 0.0) as usize;
            if terminated[e] == 1 || truncated[e] == 1 {
                if done.len() < episodes {
                    done.push((returns[e], lengths[e]));
                    truncations += truncated[e] as usize;
                    collisions += (terms[e].collision < 0.0) as usize;
                    distance += (terms[e].safe_distance < 0.0) as usize;
                }
                (returns[e], lengths[e]) = (0.0, 0);
            }
        }
    }
    let n = done.len() as f64;
    let mean_return = done.iter().map(|d| d.0).sum::<f64>() / n;
    Ok(EvalReport {
        episodes: done.len(),
        mean_return,
        std_return: (done.iter().map(|d| (d.0 - mean_return).powi(2)).sum::<f64>() / n).sqrt(),
        mean_length: done.iter().map(|d| d.1 as f64).sum::<f64>() / n,
        truncated_fraction: truncations as f64 / n,
        collision_fraction: collisions as f64 / n,
        distance_fraction: distance as f64 / n,
        occluded_step_fraction: occluded as f64 / steps.max(1) as f64,
    })
}
