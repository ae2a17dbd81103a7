#!/usr/bin/env bash
# CartPole steps per second: ours against gymnasium's CartPole-v1, on this machine, in one run.
# Installs gymnasium from PyPI into a virtual environment under target/ the first time.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/bench-venv
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet gymnasium numpy
fi
cargo build --release --quiet
ours=$(./target/release/bpa bench cartpole --json --steps 20000000)
theirs=$("$venv/bin/python" benches/gymnasium_cartpole.py 500000)
python3 - "$ours" "$theirs" <<'PY'
import json, sys
ours = json.loads(sys.argv[1])["cartpole"]["steps_per_second"]
theirs = json.loads(sys.argv[2])
print(f"bpa CartPole:        {ours:14,.0f} steps/s")
print(f"gymnasium {theirs['gymnasium']:<9} {theirs['steps_per_second']:14,.0f} steps/s")
print(f"ratio:               {ours / theirs['steps_per_second']:14.1f}x")
PY
