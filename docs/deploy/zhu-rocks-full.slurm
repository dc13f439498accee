#!/bin/bash
# One shard of zhu-rocks' full collection per array task (see docs/scale.md).
#SBATCH --job-name=excavo-zhu-shard
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=02:00:00
set -euo pipefail
: "${N:?set N, the number of shards, as in docs/scale.md}"
cd "${EXCAVO_ROOT:-$SLURM_SUBMIT_DIR}"
cargo xtask reproduce-paper zhu-rocks --profile full \
  --shard "$SLURM_ARRAY_TASK_ID/$N" --runs "${EXCAVO_RUNS:-runs}/shards"
