#!/bin/bash
# A campaign as a Slurm job array: one task per shard, each writes its own
# table; a dependent job merges them. Slurm schedules the machines.
#   sbatch --array=0-3 examples/slurm/sweep.sbatch examples/campaigns/mc-1000.toml
#   sbatch --dependency=afterok:<jobid> examples/slurm/merge.sbatch
#SBATCH --job-name=quadapt-sweep
#SBATCH --cpus-per-task=4
#SBATCH --time=00:30:00
#SBATCH --output=runs/sweep/%x-%A_%a.log
set -euo pipefail
campaign="${1:-examples/campaigns/mc-1000.toml}"
shards="${SLURM_ARRAY_TASK_COUNT:?run as a job array: sbatch --array=0-N}"
mkdir -p runs/sweep
quadapt sweep "$campaign" \
  --shard "${SLURM_ARRAY_TASK_ID}/${shards}" \
  --threads "${SLURM_CPUS_PER_TASK:-0}" \
  --out "runs/sweep/part-${SLURM_ARRAY_TASK_ID}.csv"
