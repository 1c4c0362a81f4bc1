#!/bin/bash
# A campaign as a Slurm job array: one task per shard, each writes its own
# table part-<task>.csv into DIR; a dependent job (merge.sbatch) joins them.
# Slurm schedules the machines; nothing here asks for more than one CPU, so
# it runs on any node size (a 2-CPU node runs two shards at once).
#
# The easy way, from the repository root (makes DIR first, chains the merge):
#   examples/slurm/submit.sh examples/campaigns/mc-1000.toml 4
# By hand, from the repository root, with quadapt on PATH:
#   jobid=$(sbatch --parsable --array=0-3 examples/slurm/sweep.sbatch examples/campaigns/mc-1000.toml runs/sweep)
#   sbatch --dependency=afterok:$jobid examples/slurm/merge.sbatch runs/sweep 4
# More CPUs per shard: sbatch --cpus-per-task=N ...; the thread count follows
# the allocation (SLURM_CPUS_PER_TASK, else the CPUs Slurm gave the job,
# else nproc), or set QUADAPT_THREADS.
#
# A firmware campaign (kind = "firmware", e.g. firmware-frames.toml) is
# flown the same way, one task per shard: each task flies its runs against
# the real firmware, --parallel of them at once (half the task's CPUs, at
# least 1: a firmware and its bridge keep about a core busy in real time;
# or set QUADAPT_PARALLEL), each run's logs under DIR/runs. Every firmware
# takes an instance number (its ports) under a lock in
# $QUADAPT_AUTOPILOTS/instances, so the tasks of one node must share that
# directory and the nodes must not: it defaults here to a node-local
# /var/tmp/quadapt-$USER/autopilots (not /tmp, which Slurm may make private
# to each job), unpacked there by the first task from QUADAPT_FIRMWARE_SRC
# (default ../shared/autopilots beside the clone, on a shared filesystem).
#
# The log goes to the submit directory (%x-%A_%a.out): it always exists
# when the job starts, where a directory named here might not. submit.sh
# sends it to DIR instead, after making DIR.
# Run for real on a one-node Slurm by examples/slurm/run-local.sh (times,
# job states and the merge hash: docs/PERFORMANCE.md).
#SBATCH --job-name=quadapt-sweep
#SBATCH --time=00:30:00
#SBATCH --output=%x-%A_%a.out
set -euo pipefail
campaign="${1:-examples/campaigns/mc-1000.toml}"
dir="${2:-runs/sweep}"
task="${SLURM_ARRAY_TASK_ID:?run as a job array: sbatch --array=0-N}"
shards="${SLURM_ARRAY_TASK_COUNT:?run as a job array: sbatch --array=0-N}"
# The task id is the shard index: the array must be 0..N-1 with step 1
# (a throttle such as --array=0-7%2 is fine), or shards would be skipped.
first="${SLURM_ARRAY_TASK_MIN:-0}" last="${SLURM_ARRAY_TASK_MAX:-$((shards - 1))}"
if [ "$first" != 0 ] || [ "$last" != $((shards - 1)) ]; then
  echo "sweep.sbatch: the array must be 0-$((shards - 1)) (one task per shard), is $first-$last" >&2
  exit 2
fi
# SLURM_JOB_CPUS_PER_NODE reads like "2" or "2(x3)": the first number.
per_node="${SLURM_JOB_CPUS_PER_NODE:-}"
per_node="${per_node%%[!0-9]*}"
cpus="${QUADAPT_THREADS:-${SLURM_CPUS_PER_TASK:-${per_node:-$(nproc)}}}"
mkdir -p "$dir"
if grep -Eq '^[[:space:]]*kind[[:space:]]*=[[:space:]]*"firmware"' "$campaign"; then
  parallel="${QUADAPT_PARALLEL:-$((cpus / 2))}"
  [ "$parallel" -ge 1 ] || parallel=1
  export QUADAPT_AUTOPILOTS="${QUADAPT_AUTOPILOTS:-/var/tmp/quadapt-${USER:-$(id -un)}/autopilots}"
  echo "shard $task/$shards of $campaign on $(hostname), firmware flights at once: $parallel, instances in $QUADAPT_AUTOPILOTS/instances"
  quadapt sweep "$campaign" \
    --shard "$task/$shards" \
    --parallel "$parallel" \
    --runs "$dir/runs" \
    --out "$dir/part-$task.csv"
  exit
fi
echo "shard $task/$shards of $campaign on $(hostname), threads: $cpus"
quadapt sweep "$campaign" \
  --shard "$task/$shards" \
  --threads "$cpus" \
  --out "$dir/part-$task.csv"
