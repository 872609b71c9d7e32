#!/usr/bin/env bash
# One shard of a sweep per array task (README "Slurm and Kubernetes").
#
#   sbatch --array=0-3 tools/slurm/sweep.sbatch SWEEP.toml OUT [SHARDS]
#
# Task I runs shard I/SHARDS (SHARDS: the array's task count unless given; give it when
# resubmitting one index, `--array=2`, so the count stays the array's). Each shard works in
# OUT/shard-I with `--resume`, so a task resubmitted after a failure keeps the runs it had
# finished; its report goes to OUT/reports/shard-I.json only when the shard is whole.
# MM_SWEEP names the binary (default: mm-sweep on PATH); MM_SWEEP_ARGS adds flags
# (e.g. --no-record). Threads: the task's CPUs.
#SBATCH --job-name=mm-sweep
#SBATCH --cpus-per-task=1
#SBATCH --output=mm-sweep-%A_%a.out
set -euo pipefail
sweep=${1:?usage: sbatch --array=0-(N-1) sweep.sbatch SWEEP.toml OUT [SHARDS]}
out=${2:?usage: sbatch --array=0-(N-1) sweep.sbatch SWEEP.toml OUT [SHARDS]}
shards=${3:-${SLURM_ARRAY_TASK_COUNT:?not an array task: submit with --array=0-(N-1)}}
index=${SLURM_ARRAY_TASK_ID:?not an array task: submit with --array=0-(N-1)}
mkdir -p "$out/reports"
# shellcheck disable=SC2086 # MM_SWEEP_ARGS is a list of flags
exec "${MM_SWEEP:-mm-sweep}" "$sweep" \
  --shards "$shards" \
  --resume "$out/shard-$index" \
  --report "$out/reports/shard-$index.json" \
  --threads "${SLURM_CPUS_PER_TASK:-1}" \
  ${MM_SWEEP_ARGS:-}
