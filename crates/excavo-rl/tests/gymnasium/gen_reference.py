"""Records reference trajectories from Gymnasium for excavo-rl's classic-control envs.

For each env: reset with a seed, read the initial physical state, then step a fixed action
sequence (drawn here from a seeded NumPy generator and stored) until the episode ends, recording
every observation, reward, end flag and the full float64 state after the step. The Rust tests
check every step from the recorded state before it (so that last-bit differences between NumPy's
and Rust's sin/cos cannot grow), and replay the first steps of each episode free-running. FrozenLake's transition tables are stored whole.

    python3 -m venv /tmp/gymvenv && /tmp/gymvenv/bin/pip install -r requirements.txt
    /tmp/gymvenv/bin/python gen_reference.py   # writes reference.json beside this file
"""

import json
import pathlib

import gymnasium as gym
import numpy as np


def episode(env_id, seed, policy, **kwargs):
    env = gym.make(env_id, **kwargs)
    obs, _ = env.reset(seed=seed)
    raw = env.unwrapped.s if env_id.startswith("FrozenLake") else env.unwrapped.state
    state = [float(v) for v in np.atleast_1d(raw)]
    steps = []
    rng = np.random.default_rng(seed)
    while True:
        action = policy(obs, rng)
        obs, reward, terminated, truncated, _ = env.step(action)
        raw = env.unwrapped.s if env_id.startswith("FrozenLake") else env.unwrapped.state
        steps.append(
            {
                "state": [float(v) for v in np.atleast_1d(raw)],
                "action": action.tolist() if isinstance(action, np.ndarray) else int(action),
                "obs": [float(v) for v in np.atleast_1d(obs)],
                "reward": float(reward),
                "terminated": bool(terminated),
                "truncated": bool(truncated),
            }
        )
        if terminated or truncated:
            break
    return {"env": env_id, "seed": seed, "initial_state": state, "steps": steps}


def random_discrete(n):
    return lambda obs, rng: int(rng.integers(n))


def random_torque(obs, rng):
    return rng.uniform(-2.5, 2.5, size=(1,)).astype(np.float32)


def pump_energy(obs, rng):
    return 2 if obs[1] >= 0 else 0


def balance(obs, rng):
    # A linear controller that keeps the pole up for the whole 500 steps (tests truncation).
    return int(obs[2] + 0.5 * obs[3] + 0.01 * obs[0] + 0.1 * obs[1] > 0)


def lake_table(slippery):
    env = gym.make("FrozenLake-v1", is_slippery=slippery).unwrapped
    return [
        [[[p, s, float(r), bool(t)] for (p, s, r, t) in env.P[s0][a]] for a in range(4)]
        for s0 in range(16)
    ]


def main():
    episodes = []
    for seed in (0, 1, 2):
        episodes.append(episode("CartPole-v1", seed, random_discrete(2)))
    episodes.append(episode("CartPole-v1", 3, balance))
    for seed in (0, 1):
        episodes.append(episode("Pendulum-v1", seed, random_torque))
    episodes.append(episode("MountainCar-v0", 0, random_discrete(3)))
    episodes.append(episode("MountainCar-v0", 1, pump_energy))
    # The deterministic optimal path: down, down, right, down, right, right (S -> G in 6 steps).
    path = iter([1, 1, 2, 1, 2, 2])
    episodes.append(episode("FrozenLake-v1", 0, lambda obs, rng: next(path), is_slippery=False))
    out = {
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
        "episodes": episodes,
        "frozen_lake": {"slippery": lake_table(True), "deterministic": lake_table(False)},
    }
    target = pathlib.Path(__file__).with_name("reference.json")
    target.write_text(json.dumps(out, indent=None, separators=(",", ":")) + "\n")
    print(f"wrote {target} ({len(episodes)} episodes)")


if __name__ == "__main__":
    main()
