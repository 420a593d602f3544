#!/usr/bin/env bash
# The paper's 384 runs as a Slurm job array of 16 tasks writing to one shared store.
#   sbatch examples/slurm_array.sh
# A task that is preempted or killed resumes from its checkpoints when it is requeued.
# ENGINE=native (AVX-512 nodes with a C compiler) halves the time; its runs are runs of their own.
#SBATCH --job-name=ddrive-paper
#SBATCH --array=0-15
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=02:00:00
#SBATCH --requeue
set -euo pipefail
STORE=${STORE:-$HOME/ddrive-store}
ENGINE=${ENGINE:-torch}
ddrive sweep --paper --engine "$ENGINE" --store "$STORE" --shard "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}" --jobs "${SLURM_CPUS_PER_TASK}" --json
