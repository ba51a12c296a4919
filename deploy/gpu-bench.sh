#!/usr/bin/env bash
# The grid benchmark on a machine with a real GPU: checks the wgpu kernels against the CPU
# reference on that GPU, then times the wgpu backend and the CPU backend at the paper's
# size (72 × 256 × 256) in one go and prints both tables and their ratio.
#
#   deploy/gpu-bench.sh [CONFIG]        (default config/paper.toml)
#   ITERS=50 SKIP_TESTS=1 deploy/gpu-bench.sh
#
# Needs Rust (cargo) and a Vulkan driver for the GPU (NVIDIA: the proprietary driver's
# Vulkan ICD; AMD/Intel: mesa-vulkan-drivers). Results are also written to
# target/bench-results/<UTC time>/.
set -euo pipefail
cd "$(dirname "$0")/.."

CONFIG=${1:-config/paper.toml}
ITERS=${ITERS:-30}
OUT=${OUT:-target/bench-results/$(date -u +%Y%m%dT%H%M%SZ)}

if ! command -v cargo >/dev/null 2>&1; then
    echo "error: cargo not found: install Rust (https://rustup.rs) and retry" >&2
    exit 1
fi
if [[ ! -f "$CONFIG" ]]; then
    echo "error: config $CONFIG not found" >&2
    exit 1
fi
mkdir -p "$OUT"

echo "== machine"
uname -srm
if command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader || true
fi
if command -v vulkaninfo >/dev/null 2>&1; then
    vulkaninfo --summary 2>/dev/null | grep -E "deviceName|deviceType|driverInfo" || true
fi

echo "== build"
cargo build --release
DMLOC=target/release/dmloc

if [[ "${SKIP_TESTS:-0}" != 1 ]]; then
    echo "== wgpu kernels against the CPU reference, on this GPU"
    cargo test --release -p dmloc-grid-wgpu 2>&1 | tee "$OUT/tests.txt"
fi

echo "== wgpu backend"
if ! "$DMLOC" bench grid --config "$CONFIG" --backend wgpu --iters "$ITERS" \
    | tee "$OUT/wgpu.txt"; then
    echo "error: the wgpu benchmark failed (see above); is a Vulkan driver installed?" >&2
    exit 1
fi
adapter=$(grep -m1 '^adapter:' "$OUT/wgpu.txt" || echo "adapter: unknown")
echo "$adapter"
if grep -q 'software (CPU)' <<<"$adapter"; then
    echo "warning: wgpu picked a software adapter: these are not GPU numbers" \
        "(install the GPU's Vulkan driver)" >&2
fi

echo "== CPU backend (same config, same machine)"
"$DMLOC" bench grid --config "$CONFIG" --backend cpu --iters "$ITERS" | tee "$OUT/cpu.txt"

echo "== summary ($CONFIG, median ms)"
median() { awk -v row="$1" 'index($0, row) == 1 { print $(NF - 1) }' "$2"; }
for row in "predict (separable)" "correct" "extract" "full cycle"; do
    g=$(median "$row" "$OUT/wgpu.txt")
    c=$(median "$row" "$OUT/cpu.txt")
    awk -v r="$row" -v g="$g" -v c="$c" 'BEGIN {
        printf "%-22s wgpu %9.3f   cpu %9.3f   cpu/wgpu %7.2fx\n", r, g, c, (g > 0 ? c / g : 0)
    }'
done | tee "$OUT/summary.txt"
echo "$adapter" >>"$OUT/summary.txt"
echo "results in $OUT/"
