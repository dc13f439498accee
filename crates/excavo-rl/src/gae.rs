//! Generalised advantage estimation (Schulman et al. 2016), as stable-baselines3 computes it.
//!
//! `done[t]` marks that the episode ended after step `t` (terminated or truncated), so nothing
//! bootstraps across it; a truncation's value is instead folded into its reward beforehand
//! (`r += gamma V(s_final)`, stable-baselines3's timeout handling).

/// Advantages and value targets (returns) of one rollout.
#[derive(Clone, Debug, PartialEq)]
pub struct Advantages {
    /// `A_t`.
    pub advantages: Vec<f32>,
    /// `A_t + V(s_t)`: the value function's regression targets.
    pub returns: Vec<f32>,
}

/// GAE(gamma, lambda) over a rollout of `rewards`, `values` `V(s_t)`, `done` flags and the value
/// of the state after the last step.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    done: &[bool],
    last_value: f32,
    gamma: f32,
    lambda: f32,
) -> Advantages {
    let n = rewards.len();
    let mut advantages = vec![0.0f32; n];
    let mut running = 0.0f32;
    for t in (0..n).rev() {
        let next_value = if t + 1 < n { values[t + 1] } else { last_value };
        let not_done = if done[t] { 0.0 } else { 1.0 };
        let delta = rewards[t] + gamma * next_value * not_done - values[t];
        running = delta + gamma * lambda * not_done * running;
        advantages[t] = running;
    }
    let returns = advantages.iter().zip(values).map(|(a, v)| a + v).collect();
    Advantages { advantages, returns }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_hand_computation_with_an_episode_end() {
        // Two episodes: steps 0-1 (ends after 1), then step 2 (continues; bootstrap 4.0).
        let rewards = [1.0, 2.0, 3.0];
        let values = [0.5, 1.0, 2.0];
        let done = [false, true, false];
        let (g, l) = (0.9f32, 0.8f32);
        let adv = gae(&rewards, &values, &done, 4.0, g, l);
        let d2 = 3.0 + g * 4.0 - 2.0;
        let d1 = 2.0 - 1.0; // no bootstrap past the end
        let d0 = 1.0 + g * 1.0 - 0.5;
        let want = [d0 + g * l * d1, d1, d2];
        for (a, w) in adv.advantages.iter().zip(want) {
            assert!((a - w).abs() < 1e-6, "{a} vs {w}");
        }
        for ((r, a), v) in adv.returns.iter().zip(&adv.advantages).zip(values) {
            assert!((r - (a + v)).abs() < 1e-6);
        }
    }

    #[test]
    fn lambda_one_gives_discounted_returns_minus_values() {
        let rewards = [1.0, 1.0, 1.0];
        let values = [0.3, 0.2, 0.1];
        let adv = gae(&rewards, &values, &[false, false, true], 9.0, 0.5, 1.0);
        let returns = [1.0 + 0.5 + 0.25, 1.0 + 0.5, 1.0];
        for (r, w) in adv.returns.iter().zip(returns) {
            assert!((r - w).abs() < 1e-6);
        }
    }
}
