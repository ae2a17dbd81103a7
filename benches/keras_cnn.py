"""The paper's navigation CNN in Keras (TensorFlow CPU), timed doing what one DQN update does.

Prints one JSON object. The network is the one of paper 4.2 and of the authors' code: conv 4@8x8,
8@4x4, 16@2x2 on a 64x64 RGB image, each with ReLU and a 2x2 max-pool, then dense 256 and 3
outputs; Nadam and mean squared error as the authors compile it.
Usage: python keras_cnn.py [UPDATES]
"""
import json
import os
import sys
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402
from tensorflow import keras  # noqa: E402

BATCH = 32  # our preset's batch; Keras fit's default
ACTIONS = 3
GAMMA = 0.99


def network():
    model = keras.Sequential(
        [
            keras.Input(shape=(64, 64, 3)),
            keras.layers.Conv2D(4, 8, activation="relu"),
            keras.layers.MaxPooling2D(2),
            keras.layers.Conv2D(8, 4, activation="relu"),
            keras.layers.MaxPooling2D(2),
            keras.layers.Conv2D(16, 2, activation="relu"),
            keras.layers.MaxPooling2D(2),
            keras.layers.Flatten(),
            keras.layers.Dense(256, activation="relu"),
            keras.layers.Dense(ACTIONS),
        ]
    )
    model.compile(loss="mse", optimizer=keras.optimizers.Nadam(learning_rate=0.01))
    return model


def per_call_ms(work, repeats):
    for _ in range(3):
        work()
    start = time.perf_counter()
    for _ in range(repeats):
        work()
    return (time.perf_counter() - start) * 1e3 / repeats


def main():
    updates = int(sys.argv[1]) if len(sys.argv) > 1 else 30
    rng = np.random.default_rng(0)
    images = lambda n: rng.integers(0, 256, size=(n, 64, 64, 3)).astype(np.float32) / 255.0
    states, next_states, single = images(BATCH), images(BATCH), images(1)
    rewards = rng.standard_normal(BATCH).astype(np.float32)
    actions = rng.integers(0, ACTIONS, size=BATCH)
    online, target = network(), network()

    def update():
        # the bootstrap values from the target network, then one gradient step of the online one
        # (what our update does: we take Q(s, a) of the taken actions inside the graph)
        bootstrap = target.predict_on_batch(next_states).max(axis=1)
        targets = np.zeros((BATCH, ACTIONS), np.float32)
        targets[np.arange(BATCH), actions] = rewards + GAMMA * bootstrap
        online.train_on_batch(states, targets)

    def train_only():
        online.train_on_batch(states, np.zeros((BATCH, ACTIONS), np.float32))

    print(
        json.dumps(
            {
                "tensorflow": tf.__version__,
                "threads": {
                    "intra_op": tf.config.threading.get_intra_op_parallelism_threads(),
                    "cpus": os.cpu_count(),
                },
                "update_ms_batch_32": per_call_ms(update, updates),
                "train_on_batch_ms_batch_32": per_call_ms(train_only, updates),
                "call_ms_single_state": per_call_ms(lambda: online(single, training=False), 200),
                "predict_ms_single_state": per_call_ms(
                    lambda: online.predict(single, verbose=0), 30
                ),
            }
        )
    )


if __name__ == "__main__":
    main()
