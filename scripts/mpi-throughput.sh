#!/usr/bin/env bash
# Issue 27's throughput check: swarm-train steps of 1 rank × 2 threads against 2 ranks × 1
# thread (mpirun -np 2), side by side in alternating rounds, on a 2-core machine. Prints each
# round's medians, the rate ratio (2 ranks / 1 rank; the issue asks ≥ 0.9) and the load average
# before each round: run it when nothing else is running, and copy the figures into
# docs/performance.md ("Over MPI") with what else was running.
#
#   scripts/mpi-throughput.sh [ROUNDS] [REPEATS]   (default 3 rounds of 5 steps after 1 warm-up)
#
# Needs a binary built with the mpi feature (cargo build --release --features mpi) and Open MPI.
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
repeats=${2:-5}
bin=${NEURAL_OC_BIN:-${CARGO_TARGET_DIR:-target}/release/neural-oc}
mpi=(mpirun --allow-run-as-root --oversubscribe --bind-to none -np 2 -x NEURAL_OC_THREADS=1)
median() { awk '$1 ~ /^swarm-train/ {print $3}' | tail -1; }
for round in $(seq "$rounds"); do
    load=$(cut -d' ' -f1 /proc/loadavg)
    one=$(NEURAL_OC_THREADS=2 "$bin" bench --workload swarm-train --repeats "$repeats" | median)
    two=$("${mpi[@]}" "$bin" bench --workload swarm-train --repeats "$repeats" | median)
    ratio=$(awk -v a="$one" -v b="$two" 'BEGIN {printf "%.2f", a / b}')
    echo "round $round (load $load): 1 rank x 2 threads $one s, 2 ranks x 1 thread $two s, rate ratio $ratio"
done
