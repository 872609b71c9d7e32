#!/usr/bin/env bash
# Joins the shard reports once every array task has succeeded (README "Slurm and Kubernetes"):
#
#   sweep=$(sbatch --parsable --array=0-3 tools/slurm/sweep.sbatch SWEEP.toml OUT)
#   sbatch --dependency=afterok:$sweep tools/slurm/merge.sbatch sweep OUT
#
# (`regress` for regress.sbatch's reports). A sweep writes OUT/merged/summary.json, .csv and
# the figures; both print the whole report to the job's output, and exit as the whole run
# would (1: limits broken / regression found). A missing shard is named by its index.
#SBATCH --job-name=mm-merge
#SBATCH --output=mm-merge-%j.out
set -euo pipefail
kind=${1:?usage: sbatch merge.sbatch sweep|regress OUT}
out=${2:?usage: sbatch merge.sbatch sweep|regress OUT}
shopt -s nullglob
reports=("$out"/reports/shard-*.json)
case "$kind" in
  sweep) exec "${MM_SWEEP:-mm-sweep}" merge --out "$out/merged" "${reports[@]}" ;;
  regress) exec "${MM_REGRESS:-mm-regress}" merge "${reports[@]}" ;;
  *) echo "merge.sbatch: the kind is sweep or regress, not \`$kind\`" >&2; exit 2 ;;
esac
