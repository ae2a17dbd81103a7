"""Stable-Baselines3's DQN on CartPole-v1 with the RL Baselines3 Zoo's settings, one seed, one
thread: what benches/cartpole_vs_sb3.sh puts beside `bpa`. Prints one JSON object: episodes in
the training steps, the final training average-100, a greedy evaluation and the wall time.

Usage: sb3_cartpole.py SEED [STEPS] [EVAL_EPISODES]
"""

import json
import sys
import time

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.monitor import Monitor

# rl-baselines3-zoo, hyperparams/dqn.yml, CartPole-v1 (the settings cartpole-sb3-zoo.toml maps).
ZOO = dict(
    learning_rate=2.3e-3,
    batch_size=64,
    buffer_size=100_000,
    learning_starts=1000,
    gamma=0.99,
    target_update_interval=10,
    train_freq=256,
    gradient_steps=128,
    exploration_fraction=0.16,
    exploration_final_eps=0.04,
    policy_kwargs=dict(net_arch=[256, 256]),
)


def main(seed, steps, eval_episodes):
    torch.set_num_threads(1)
    env = Monitor(gym.make("CartPole-v1"))
    model = DQN("MlpPolicy", env, seed=seed, verbose=0, device="cpu", **ZOO)
    started = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - started
    rewards = env.get_episode_rewards()
    final = float(np.mean(rewards[-100:])) if rewards else 0.0
    # Greedy play of the trained network, on episodes seeded apart from training's.
    play = gym.make("CartPole-v1")
    greedy = []
    for k in range(eval_episodes):
        obs, _ = play.reset(seed=10_000 + 1000 * seed + k)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = play.step(int(action))
            total += reward
            done = terminated or truncated
        greedy.append(total)
    json.dump(
        {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "seed": seed,
            "steps": steps,
            "episodes": len(rewards),
            "final_average_100": final,
            "greedy_mean": float(np.mean(greedy)),
            "greedy_500": int(sum(r >= 500 for r in greedy)),
            "wall_s": wall,
        },
        sys.stdout,
    )
    print()


if __name__ == "__main__":
    main(
        int(sys.argv[1]),
        int(sys.argv[2]) if len(sys.argv) > 2 else 50_000,
        int(sys.argv[3]) if len(sys.argv) > 3 else 20,
    )
