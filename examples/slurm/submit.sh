#!/bin/bash
# Submit a campaign as a Slurm job array plus the merge that waits for it:
#   examples/slurm/submit.sh [CAMPAIGN] [SHARDS] [DIR]
#   examples/slurm/submit.sh examples/campaigns/mc-1000.toml 4 runs/sweep
# Run it from the repository root (the jobs run in the submit directory and
# read CAMPAIGN from there) with quadapt on PATH (sbatch hands the jobs this
# environment). On a cluster of several nodes DIR must be on a filesystem
# they all see: the merge reads every shard's part.
#
# DIR is made here, before anything is submitted, because Slurm opens a
# job's --output file before the job's own commands run: a log in a missing
# directory fails the task at launch. Each shard asks for Slurm's default
# share of a node (one CPU): set QUADAPT_CPUS_PER_TASK=N for more (the
# shard's threads follow). QUADAPT_SBATCH_ARGS adds options to both jobs
# (e.g. "--partition=short --account=me").
# Prints "ARRAY_JOB_ID MERGE_JOB_ID" on stdout.
set -euo pipefail
campaign="${1:-examples/campaigns/mc-1000.toml}"
shards="${2:-4}"
dir="${3:-runs/sweep}"
here="$(cd "$(dirname "$0")" && pwd)"
case "$shards" in
  '' | *[!0-9]* | 0) echo "submit.sh: SHARDS must be a whole number >= 1, is '$shards'" >&2; exit 2 ;;
esac
[ -r "$campaign" ] || { echo "submit.sh: no campaign file $campaign (run from the repository root)" >&2; exit 2; }
command -v quadapt >/dev/null || { echo "submit.sh: quadapt is not on PATH (the jobs run it from PATH)" >&2; exit 2; }
mkdir -p "$dir"
read -r -a common <<< "${QUADAPT_SBATCH_ARGS:-}"
cpus=()
if [ -n "${QUADAPT_CPUS_PER_TASK:-}" ]; then
  case "$QUADAPT_CPUS_PER_TASK" in
    *[!0-9]* | 0) echo "submit.sh: QUADAPT_CPUS_PER_TASK must be a whole number >= 1" >&2; exit 2 ;;
  esac
  # Slurm accepts a request no node can hold and leaves it PENDING
  # (PartitionConfig) for ever: refuse it here instead.
  largest="$(sinfo -h -N -o %c 2>/dev/null | tr -dc '0-9\n' | sort -n | tail -1)"
  if [ -n "$largest" ] && [ "$QUADAPT_CPUS_PER_TASK" -gt "$largest" ]; then
    echo "submit.sh: QUADAPT_CPUS_PER_TASK=$QUADAPT_CPUS_PER_TASK but the largest node has $largest CPUs" >&2
    exit 2
  fi
  cpus=(--cpus-per-task="$QUADAPT_CPUS_PER_TASK")
fi
array="$(sbatch --parsable "${common[@]}" "${cpus[@]}" --array="0-$((shards - 1))" \
  --output="$dir/%x-%A_%a.out" "$here/sweep.sbatch" "$campaign" "$dir")"
array="${array%%;*}" # --parsable prints "id;cluster" on a federation
# afterok: the merge runs only when every task of the array completed with
# exit 0; --kill-on-invalid-dep cancels it when a task failed, rather than
# leaving it pending (DependencyNeverSatisfied) for ever.
merge="$(sbatch --parsable "${common[@]}" --dependency="afterok:$array" --kill-on-invalid-dep=yes \
  --output="$dir/%x-%j.out" "$here/merge.sbatch" "$dir" "$shards")"
merge="${merge%%;*}"
echo "submitted array job $array ($shards shards of $campaign) and merge job $merge; results in $dir/campaign.csv" >&2
echo "$array $merge"
