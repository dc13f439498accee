#!/bin/bash
# Merges the N shards of zhu-rocks' full collection and finishes the run (see docs/scale.md).
#SBATCH --job-name=excavo-zhu-merge
#SBATCH --cpus-per-task=2
#SBATCH --mem=8G
#SBATCH --time=04:00:00
set -euo pipefail
: "${N:?set N, the number of shards, as in docs/scale.md}"
cd "${EXCAVO_ROOT:-$SLURM_SUBMIT_DIR}"
runs="${EXCAVO_RUNS:-runs}"
cargo xtask merge-runs "$runs"/shards/zhu-rocks-shard-*-of-"$N"-full-* --into "$runs/zhu-rocks-full"
cargo xtask reproduce-paper --run "$runs/zhu-rocks-full"
