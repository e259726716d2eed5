#!/bin/bash
# A regression set on Slurm: a job array runs the manifest as shards, one array task a
# shard, then a report job runs after all of them (afterany: also when some failed).
#
# Submit both from a login node with
#   bash deploy/slurm/batch.sbatch MANIFEST OUT [BASELINE]
# which submits this file as the array and the dependent report job. Inside the array,
# each task takes shard SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN of
# SLURM_ARRAY_TASK_COUNT (stereoservo reads them itself); keep --array a contiguous
# range with step 1 (a `%N` limit on running tasks is fine). A re-submitted or requeued
# task redoes only the recordings without a summary.json. Each task asks for 2 CPUs and
# 2 GB: the nodes need RealMemory >= 2048 in slurm.conf (1 MB unless set), else sbatch
# refuses the array ("Memory specification can not be satisfied").
#SBATCH --job-name=stereoservo-batch
#SBATCH --array=0-3
#SBATCH --cpus-per-task=2
#SBATCH --mem=2G
#SBATCH --time=02:00:00
#SBATCH --requeue
#SBATCH --output=stereoservo-batch-%A_%a.out
set -euo pipefail

MANIFEST=${1:?usage: batch.sbatch MANIFEST OUT [BASELINE]}
OUT=${2:?usage: batch.sbatch MANIFEST OUT [BASELINE]}
BASELINE=${3:-}

if [ -z "${SLURM_ARRAY_TASK_ID:-}" ]; then
    # On the login node: submit the array, then the report depending on it.
    # (--parsable prints "id" or "id;cluster".)
    array_id=$(sbatch --parsable "$0" "$MANIFEST" "$OUT" "$BASELINE")
    array_id=${array_id%%;*}
    report_args=("$OUT" --json "$OUT/report.json" --markdown "$OUT/report.md")
    if [ -n "$BASELINE" ]; then
        report_args+=(--baseline "$BASELINE")
    fi
    report_id=$(sbatch --parsable --dependency="afterany:${array_id}" --job-name=stereoservo-report \
        --cpus-per-task=1 --time=00:30:00 --output=stereoservo-report-%j.out \
        --wrap="stereoservo report $(printf '%q ' "${report_args[@]}")")
    echo "submitted array ${array_id} and report ${report_id%%;*}"
    exit 0
fi

# In an array task: one shard, as many recordings at a time as the task has CPUs.
exec stereoservo batch "$MANIFEST" --out "$OUT" --jobs "${SLURM_CPUS_PER_TASK:-1}"
