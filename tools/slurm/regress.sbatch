#!/usr/bin/env bash
# One shard of the regression suite per array task (README "Slurm and Kubernetes").
#
#   sbatch --array=0-3 tools/slurm/regress.sbatch SUITE_DIR OUT [SHARDS]
#
# Task I checks shard I/SHARDS of the suite and writes OUT/reports/shard-I.json. Exit 1 (a
# regression) fails the task, and so holds back a merge submitted with afterok: run the merge
# with afterany to see the report of a failing suite. MM_REGRESS names the binary.
#SBATCH --job-name=mm-regress
#SBATCH --cpus-per-task=1
#SBATCH --output=mm-regress-%A_%a.out
set -euo pipefail
suite=${1:?usage: sbatch --array=0-(N-1) regress.sbatch SUITE_DIR OUT [SHARDS]}
out=${2:?usage: sbatch --array=0-(N-1) regress.sbatch SUITE_DIR OUT [SHARDS]}
shards=${3:-${SLURM_ARRAY_TASK_COUNT:?not an array task: submit with --array=0-(N-1)}}
index=${SLURM_ARRAY_TASK_ID:?not an array task: submit with --array=0-(N-1)}
mkdir -p "$out/reports"
exec "${MM_REGRESS:-mm-regress}" "$suite" \
  --shards "$shards" \
  --report "$out/reports/shard-$index.json"
