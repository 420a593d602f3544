#!/usr/bin/env bash
# A shell-scripted sweep: the paper's grid in 4 shards, run one after another (or spread
# them over machines that share the store). Rerunning the script resumes where it stopped.
# ENGINE=native (AVX-512 and a C compiler) halves the time; its runs are runs of their own.
set -euo pipefail
STORE=${STORE:-artifacts}
SHARDS=${SHARDS:-4}
ENGINE=${ENGINE:-torch}
mkdir -p "$STORE"
for ((i = 0; i < SHARDS; i++)); do
    ddrive sweep --paper --engine "$ENGINE" --store "$STORE" --shard "$i/$SHARDS" --json > "$STORE/shard-$i.json"
done
echo "sweep done; the sweep records are in $STORE/sweeps/"
