#!/usr/bin/env bash
# The paper's navigation CNN: our DQN update and single-state inference against Keras's
# (tensorflow-cpu 2.15.1, the authors' framework), timed on this machine in one run.
# Installs TensorFlow from PyPI into a virtual environment under target/ the first time.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/bench-venv-keras
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet tensorflow-cpu==2.15.1
fi
cargo build --release --quiet
bpa="${CARGO_TARGET_DIR:-target}/release/bpa"
rounds=${1:-3}
for round in $(seq "$rounds"); do
  ours=$("$bpa" bench navigation --json)
  theirs=$("$venv/bin/python" benches/keras_cnn.py 30)
  python3 - "$round" "$ours" "$theirs" <<'PY'
import json, sys
round_, ours, theirs = sys.argv[1], json.loads(sys.argv[2])["navigation"], json.loads(sys.argv[3])
update, infer = ours["train_step_ms_cnn_paper_batch_32"], ours["inference_ms_cnn_paper"]
print(f"round {round_}")
print(f"  DQN update, batch 32     bpa {update:7.2f} ms   Keras predict_on_batch + train_on_batch "
      f"{theirs['update_ms_batch_32']:7.2f} ms   ratio {theirs['update_ms_batch_32'] / update:5.2f}x")
print(f"  train_on_batch alone                      {theirs['train_on_batch_ms_batch_32']:7.2f} ms")
print(f"  one state                bpa {infer:7.3f} ms   Keras model(x) "
      f"{theirs['call_ms_single_state']:7.3f} ms   ratio {theirs['call_ms_single_state'] / infer:5.1f}x"
      f"   predict {theirs['predict_ms_single_state']:6.2f} ms")
PY
done
