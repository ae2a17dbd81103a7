"""Steps per second of gymnasium's CartPole-v1 with random actions, resets included.

Prints one JSON object. Used by benches/cartpole_vs_gymnasium.sh.
"""
import json
import sys
import time

import gymnasium as gym
import numpy as np

steps = int(sys.argv[1]) if len(sys.argv) > 1 else 500_000
env = gym.make("CartPole-v1")
env.reset(seed=1)
actions = np.random.default_rng(1).integers(0, 2, size=steps)
start = time.perf_counter()
for a in actions:
    _, _, terminated, truncated, _ = env.step(int(a))
    if terminated or truncated:
        env.reset()
seconds = time.perf_counter() - start
print(json.dumps({"steps": steps, "seconds": seconds, "steps_per_second": steps / seconds,
                  "gymnasium": gym.__version__}))
