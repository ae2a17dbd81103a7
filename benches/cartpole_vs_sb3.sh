#!/usr/bin/env bash
# bpa's DQN beside Stable-Baselines3's on RL Baselines3 Zoo's CartPole-v1 settings
# (deploy/experiments/cartpole-sb3-zoo.toml maps them field by field), seed by seed, one after
# the other, each pinned to one core of this machine (`taskset -c`; SB3 with one torch thread).
# Prints per seed and system: episodes in the 50 000 steps, the final training average-100, a
# 20-episode greedy evaluation (mean reward, episodes at 500) and the wall time; then the
# medians side by side and the wall-time ratio.
# Installs stable-baselines3 2.9.2 and torch 2.15.0 (PyPI's wheel, run on the CPU) into
# target/sb3-venv the first time.   Usage: benches/cartpole_vs_sb3.sh [SEEDS]   (default 0-4)
set -euo pipefail
cd "$(dirname "$0")/.."
seeds=${1:-0,1,2,3,4}
core=${BENCH_CORE:-1}
venv=target/sb3-venv
if ! "$venv/bin/python" -c "import stable_baselines3, torch" 2>/dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet torch==2.15.0 stable-baselines3==2.9.2
fi
cargo build --release --quiet
bin=${CARGO_TARGET_DIR:-target}/release/bpa
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
rows="$work/rows.jsonl"
for seed in ${seeds//,/ }; do
  # Ours: the experiment file with this one seed, then `bpa eval` of its final policy.
  sed "s/^seeds = .*/seeds = [$seed]/" deploy/experiments/cartpole-sb3-zoo.toml >"$work/e.toml"
  taskset -c "$core" "$bin" run "$work/e.toml" --out "$work/ours-$seed" --no-progress \
    --learner-workers 1 >/dev/null 2>&1
  dir="$work/ours-$seed/cartpole-sb3-zoo"
  taskset -c "$core" "$bin" eval --json --episodes 20 \
    --policy "$dir/checkpoints/cartpole-baseline-none-s$seed.bpk" >"$work/eval.json"
  python3 - "$dir" "$seed" "$work/eval.json" >>"$rows" <<'PY'
import csv, json, sys
dir, seed, evalf = sys.argv[1], int(sys.argv[2]), sys.argv[3]
rows = list(csv.DictReader(open(f"{dir}/runs/cartpole-baseline-none-s{seed}/episodes.csv")))
rewards = [float(r["reward"]) for r in rows]
ev = json.load(open(evalf))
print(json.dumps({"system": "bpa", "seed": seed, "episodes": len(rows),
                  "steps": sum(int(r["steps"]) for r in rows),
                  "final_average_100": sum(rewards[-100:]) / len(rewards[-100:]),
                  "greedy_mean": ev["mean_reward"], "greedy_500": ev["successes"],
                  "wall_s": json.load(open(f"{dir}/summary.json"))["wall_seconds"]}))
PY
  # Theirs, on the same core.
  taskset -c "$core" "$venv/bin/python" benches/sb3_cartpole.py "$seed" 50000 20 \
    | python3 -c "import json,sys; d=json.loads(sys.stdin.read()); d['system']='sb3'; print(json.dumps(d))" >>"$rows"
done
python3 - "$rows" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
print(f"{'seed':>4} {'system':<6} {'episodes':>8} {'final avg-100':>13} {'greedy mean':>11} {'at 500':>6} {'wall s':>7}")
for r in rows:
    print(f"{r['seed']:>4} {r['system']:<6} {r['episodes']:>8} {r['final_average_100']:>13.1f} "
          f"{r['greedy_mean']:>11.1f} {r['greedy_500']:>4}/20 {r['wall_s']:>7.1f}")
med = lambda s, k: statistics.median(r[k] for r in rows if r["system"] == s)
for k in ["final_average_100", "greedy_mean", "wall_s"]:
    print(f"median {k:<18} bpa {med('bpa', k):8.1f}   sb3 {med('sb3', k):8.1f}")
print(f"wall-time ratio (sb3 / bpa, medians): {med('sb3', 'wall_s') / med('bpa', 'wall_s'):.2f}x")
PY
