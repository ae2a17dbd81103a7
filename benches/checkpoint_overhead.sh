#!/usr/bin/env bash
# The paper's CartPole grid with the default checkpoint interval beside the same grid with
# checkpoints every 10^9 episodes (none but the final one), on this machine, one after the
# other; prints both wall times and their ratio. Usage: benches/checkpoint_overhead.sh [FILE]
set -euo pipefail
cd "$(dirname "$0")/.."
file=${1:-deploy/experiments/cartpole-paper.toml}
cargo build --release --quiet
bin=${CARGO_TARGET_DIR:-target}/release/bpa
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
name=$(sed -n 's/^name = "\(.*\)"/\1/p' "$file" | head -1)
wall() {  # $1: every_episodes
  sed "s/^name = \".*\"/name = \"$name-ckpt-$1\"/" "$file" >"$work/e.toml"
  printf '\n[checkpoint]\nevery_episodes = %s\n' "$1" >>"$work/e.toml"
  "$bin" run "$work/e.toml" --out "$work" --no-progress >/dev/null 2>&1
  python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['wall_seconds'])" \
    "$work/$name-ckpt-$1/summary.json"
}
without=$(wall 1000000000)
with=$(wall 25)
python3 - "$without" "$with" <<'PY'
import sys
without, with_ = map(float, sys.argv[1:])
print(f"without checkpoints: {without:8.1f} s")
print(f"every 25 episodes:   {with_:8.1f} s")
print(f"ratio:               {with_ / without:8.3f}")
PY
