#!/bin/bash
# Merge the job array's parts (refuses a missing or repeated shard).
#SBATCH --job-name=quadapt-sweep-merge
#SBATCH --time=00:05:00
#SBATCH --output=runs/sweep/%x-%j.log
set -euo pipefail
quadapt sweep merge runs/sweep/part-*.csv --out runs/sweep/campaign.csv
