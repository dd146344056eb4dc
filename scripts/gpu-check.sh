#!/usr/bin/env bash
# The GPU check (issue 14, item 4): run once on a machine with an NVIDIA GPU, then copy the
# figures it prints into docs/performance.md ("GPU") with the card's name.
#
# What it measures, in this order:
#   1. the card (nvidia-smi) and the build with `--features cuda,wgpu` (wall time);
#   2. tests/device_parity.rs on cuda and wgpu against ndarray, both required
#      (CI=true NEURAL_OC_CI_DEVICES=cuda,wgpu): the reference corridor and swarm50 weights,
#      ∇Φ, the loss and its parameter gradients on a fixed batch, 20 training iterations, a
#      checkpoint across devices;
#   3. `neural-oc bench --device ndarray,cuda,wgpu --json` for corridor-train and swarm-train at
#      the reference scale (corridor d=4, m=32, n=1024, n_t=20: median of 10 iterations after 2
#      warm-up; swarm d=150, m=512, n=1024, n_t=26: median of 3 after 1), each row with its
#      peak resident memory (host memory; GPU memory is not measured).
#
# How long (estimated, not yet run on a GPU): on a 16-core machine about 6–8 minutes to build
# burn with cuda and wgpu from scratch (on 2 cores the flex,wgpu build alone is ~35 CPU
# minutes), under a minute of parity tests and about 1.5 minutes of benchmarks (the ndarray
# swarm rows dominate): under 10 minutes in all. Each step prints its wall time.
#
# Needs: Rust ≥ 1.95, the NVIDIA driver (libcuda.so) and NVRTC (libnvrtc.so, from the CUDA
# toolkit or `pip install nvidia-cuda-nvrtc-cu12`), which burn's CUDA backend compiles its
# kernels with at run time; wgpu uses the card through its Vulkan driver. Results go to
# $OUT if set, else results/gpu-check/ (git-ignored).
#
# Network at build time: `--features cuda` pulls cubecl-llvm, whose build script downloads an
# LLVM bundle (tracel-llvm 23.1.0-4) into ~/.local/share/tracel/ unless it is already there
# (found 2026-12-14: `cargo clippy --features cuda` fails offline with "failed to lookup address
# information" in tracel-llvm-bundler's build script). On a machine without network, put that
# folder in place first; the script warns when it is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-results/gpu-check}
mkdir -p "$out"

step() {
    local name=$1
    shift
    local start=$SECONDS
    echo "==> $name" | tee -a "$out/steps.txt"
    "$@"
    echo "==> $name: $((SECONDS - start)) s" | tee -a "$out/steps.txt"
}

: >"$out/steps.txt"
llvm_bundle=$HOME/.local/share/tracel/tracel-llvm-23.1.0-4
if [ ! -e "$llvm_bundle/.tracel-llvm-installed" ]; then
    echo "warning: $llvm_bundle is absent; the cuda build downloads it (needs network)" |
        tee -a "$out/steps.txt"
fi
if command -v nvidia-smi >/dev/null; then
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/card.csv"
else
    echo "no nvidia-smi: is there an NVIDIA GPU and driver here?" | tee "$out/card.csv"
fi
nproc | sed 's/^/cores: /' | tee -a "$out/card.csv"

features=cuda,wgpu
step "build (--features $features)" \
    cargo build --release --features "$features" --bin neural-oc
step "build device parity" \
    cargo test --release --features "$features" --test device_parity --no-run
# Collect the parity result but go on to the benchmarks either way.
parity_status=0
step "device parity on cuda and wgpu" env CI=true NEURAL_OC_CI_DEVICES=cuda,wgpu \
    cargo test --release --features "$features" --test device_parity -- --nocapture \
    >"$out/parity.txt" 2>&1 || parity_status=$?
tail -5 "$out/parity.txt"

bin=target/release/neural-oc
for workload in corridor-train swarm-train; do
    step "bench $workload" "$bin" bench --workload "$workload" --device ndarray,cuda,wgpu \
        --json | tee -a "$out/bench.jsonl"
done

echo "parity exit status: $parity_status (0 = every check passed on cuda and wgpu)"
echo "results in $out/: card.csv, steps.txt, parity.txt, bench.jsonl"
exit "$parity_status"
