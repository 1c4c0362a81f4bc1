#!/bin/bash
# Merge the job array's parts into DIR/campaign.csv, the table the unsharded
# `quadapt sweep` writes, byte for byte (refuses a missing or repeated shard);
# for a firmware campaign also DIR/campaign.md, its markdown table.
# Submit it after the array with afterok, so that it runs only when every
# shard succeeded (a failed shard leaves it DependencyNeverSatisfied):
#   sbatch --dependency=afterok:<array job id> examples/slurm/merge.sbatch runs/sweep 4
# With SHARDS given it merges part-0..SHARDS-1 exactly (a stale part of an
# earlier, wider array in DIR is not picked up); without, every part-*.csv.
#SBATCH --job-name=quadapt-sweep-merge
#SBATCH --time=00:05:00
#SBATCH --output=%x-%j.out
set -euo pipefail
dir="${1:-runs/sweep}"
shards="${2:-}"
if [ -n "$shards" ]; then
  parts=()
  for ((k = 0; k < shards; k++)); do parts+=("$dir/part-$k.csv"); done
else
  parts=("$dir"/part-*.csv)
fi
quadapt sweep merge "${parts[@]}" --out "$dir/campaign.csv"
# A firmware campaign's table also as markdown (a line per vehicle and case).
if head -2 "$dir/campaign.csv" | grep -q '^run,vehicle,firmware,'; then
  quadapt sweep table "$dir/campaign.csv" --out "$dir/campaign.md"
fi
