#!/bin/bash
# Runs one BPA experiment across the nodes of this Slurm job:
#
#   sbatch [SBATCH OPTIONS] deploy/slurm/bpa.sbatch EXPERIMENT.toml [bpa run flags]
#
# e.g. sbatch --nodes=4 deploy/slurm/bpa.sbatch deploy/experiments/cartpole-paper.toml \
#          --learner-shards 2 --advisor-shards 2
#
# The launcher (results, progress lines, --dashboard) runs here, on the job's first node; it
# starts every other role as an srun step: learner and advisor shards spread over the nodes,
# actors of the pool on every node, all over zenoh with keys made in the results folder. Results
# go to --out (default: results/ in the directory you submitted from), which every node must
# share (checkpoints are written there by the learner and advisor shards on their nodes).
#
# scancel stops the job cleanly: the launcher takes SIGTERM, stops the roles, keeps the
# checkpoints and writes the report of what finished. Submit the same command again with
# --resume to go on from the checkpoints; a job Slurm requeues (--requeue below) does that by
# itself.
#
# bpa is the one on PATH, or $BPA (sbatch passes your environment on: BPA=/path/to/bpa sbatch …).
#
#SBATCH --job-name=bpa            # the name squeue shows
#SBATCH --nodes=2                 # hosts; more nodes spread the shards and actors further
#SBATCH --ntasks-per-node=1       # one task per node: each role is an srun step that shares it (--overlap)
#SBATCH --cpus-per-task=2         # cores per node; the roles on a node share them
#SBATCH --time=04:00:00           # wall-clock limit; a job that runs out keeps its checkpoints (--resume goes on)
#SBATCH --requeue                 # a job Slurm requeues (preemption, a failed node) starts again with --resume
#SBATCH --open-mode=append        # a requeued job appends to the same output file
#SBATCH --output=bpa-%j.out       # the launcher's terminal: progress lines and where the report is
#SBATCH --signal=B:TERM@120       # SIGTERM 2 minutes before the time limit, so that the run stops cleanly

set -euo pipefail

if [ $# -lt 1 ]; then
    echo "usage: sbatch [SBATCH OPTIONS] bpa.sbatch EXPERIMENT.toml [bpa run flags]" >&2
    exit 2
fi
experiment=$1
shift

bpa=${BPA:-$(command -v bpa || true)}
if [ -z "$bpa" ] || [ ! -x "$bpa" ]; then
    echo "bpa.sbatch: no bpa binary: put it on PATH or set BPA=/path/to/bpa" >&2
    exit 2
fi

# Requeued by Slurm: go on from the checkpoints rather than refusing the folder it left.
resume=()
if [ "${SLURM_RESTART_COUNT:-0}" -gt 0 ]; then
    resume=(--resume)
fi

echo "bpa.sbatch: job ${SLURM_JOB_ID:-?} on ${SLURM_JOB_NODELIST:-?}: $bpa run $experiment --slurm ${resume[*]} $*"
exec "$bpa" run "$experiment" --slurm --no-progress "${resume[@]}" "$@"
