//! Generalised advantage estimation over a `[steps, envs]` rollout, step-major.

/// Advantages and returns (advantages + values) for a rollout, step-major like the inputs.
///
/// `dones[t * envs + e]` marks that the episode of env `e` ended at step `t` (terminated or
/// truncated): nothing flows back across it. Truncation is bootstrapped by the caller, who adds
/// γ V(final observation) to that step's reward, so termination and truncation differ only there.
/// `next_values` are the values of the observations after the last step.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[u8],
    next_values: &[f32],
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let mut advantages = vec![0.0f32; rewards.len()];
    let mut returns = vec![0.0f32; rewards.len()];
    let envs = next_values.len();
    let steps = rewards.len() / envs.max(1);
    let mut last = vec![0.0f32; envs];
    for t in (0..steps).rev() {
        for e in 0..envs {
            let i = t * envs + e;
            let not_done = 1.0 - dones[i] as f32;
            let next_value = if t + 1 == steps { next_values[e] } else { values[i + envs] };
            let delta = rewards[i] + gamma * next_value * not_done - values[i];
            last[e] = delta + gamma * lambda * not_done * last[e];
            advantages[i] = last[e];
            returns[i] = last[e] + values[i];
        }
    }
    (advantages, returns)
}
