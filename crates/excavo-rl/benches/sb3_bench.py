#!/usr/bin/env python3
"""The stable-baselines3 side of `cargo xtask bench rl`: the runs of examples/rl_bench.rs with the
same hyper-parameters, timed in-process (imports and set-up excluded), on one thread.

Prints one JSON line with the fields rl_bench prints. Usage:
    sb3_bench.py dqn-cartpole --preset zoo|cloud-rassor --seed S --steps N
    sb3_bench.py trpo-pendulum --seed S --steps N
"""
import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import TRPO
from stable_baselines3 import DQN
from stable_baselines3.common.evaluation import evaluate_policy


def dqn_kwargs(preset, steps):
    if preset == "cloud-rassor":
        # excavo's DqnConfig::cloud_rassor(): cloud-rassor's Table 2, one update per step.
        return dict(learning_rate=2.7e-4, buffer_size=50_000, learning_starts=100, batch_size=32,
                    tau=0.01, gamma=0.99, train_freq=1, gradient_steps=1, target_update_interval=1,
                    exploration_fraction=min(1.0, 0.1 * 189_000 / steps), exploration_initial_eps=1.0,
                    exploration_final_eps=0.1, max_grad_norm=10, policy_kwargs=dict(net_arch=[64, 64]))
    # excavo's DqnConfig::cartpole_zoo(): the RL Zoo's CartPole settings, 8,000-step decay.
    return dict(learning_rate=2.3e-3, buffer_size=100_000, learning_starts=1_000, batch_size=64,
                tau=1.0, gamma=0.99, train_freq=256, gradient_steps=128, target_update_interval=10,
                exploration_fraction=min(1.0, 8_000 / steps), exploration_initial_eps=1.0,
                exploration_final_eps=0.04, max_grad_norm=10, policy_kwargs=dict(net_arch=[256, 256]))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("scenario")
    p.add_argument("--preset", default="zoo")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None)
    a = p.parse_args()
    torch.set_num_threads(1)
    if a.scenario == "dqn-cartpole":
        steps = a.steps or 100_000
        env = gym.make("CartPole-v1")
        model = DQN("MlpPolicy", env, seed=a.seed, device="cpu", **dqn_kwargs(a.preset, steps))
    elif a.scenario == "trpo-pendulum":
        steps = a.steps or 200_000
        env = gym.make("Pendulum-v1")
        model = TRPO("MlpPolicy", env, seed=a.seed, device="cpu", cg_max_steps=10)
    else:
        raise SystemExit(f"unknown scenario {a.scenario}")
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - start
    returns = [ep["r"] for ep in model.ep_info_buffer]  # the last 100 episodes (ep_rew_mean)
    final_eval, _ = evaluate_policy(model, gym.make(env.spec.id), n_eval_episodes=10, deterministic=True)
    print(json.dumps({
        "impl": "sb3", "scenario": a.scenario, "preset": a.preset, "seed": a.seed, "steps": steps,
        "wall_s": wall, "steps_per_s": steps / wall,
        "final_return": float(np.mean(returns)) if returns else None,
        "best_eval": None, "final_eval": float(final_eval),
    }))


if __name__ == "__main__":
    main()
