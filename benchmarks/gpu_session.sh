#!/usr/bin/env bash
# The GPU machine's part of a session, in pieces that each fit one 10-minute device call:
#   bash benchmarks/gpu_session.sh tests    # the CUDA-parametrised tests + the CPU/CUDA agreement test
#   bash benchmarks/gpu_session.sh kernels  # marker-kernel throughput and the model's per-stage times
#   bash benchmarks/gpu_session.sh stokes   # Stokes GPU figures (T_eff, sinking sphere to 1e-8)
# Expects warp staged by .gpu/stage.sh (PYTHONPATH=$PWD:/tmp/site) and $OUT for the results.
# The CPU compiler (warp-clang.so) is not part of the staged wheel: .gpu/warp-clang.so.xz, when carried,
# is unpacked so that CPU kernels (the agreement test) build there too.
set -u
OUT=${OUT:-out/gpu}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
if [ -f .gpu/warp-clang.so.xz ] && [ ! -f /tmp/site/warp/bin/warp-clang.so ]; then
  xz -dc .gpu/warp-clang.so.xz > /tmp/site/warp/bin/warp-clang.so
fi
# each stage under its own time limit (seconds, 2nd argument), so the copy to $OUT still runs
LIMIT=${2:-540}
case "${1:-}" in
  tests)
    nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.sm --format=csv | tee "$OUT/gpu.txt"
    timeout "$LIMIT" python -m pytest -q -p no:cacheprovider tests -k "cuda" 2>&1 | tee "$OUT/pytest_cuda.log" | tail -15
    ;;
  kernels)
    timeout $((LIMIT / 3)) python benchmarks/transfer.py --sizes 128 256 --out "$OUT" 2>&1 | tee "$OUT/transfer.log" | grep -v "^Warp\|^   "
    timeout $((2 * LIMIT / 3)) python benchmarks/model_stages.py --device cuda --steps 3 --out "$OUT" 2>&1 | tee "$OUT/model_stages.log" | tail -14
    ;;
  stokes)
    timeout "$LIMIT" python benchmarks/stokes.py --gpu 2>&1 | tee "$OUT/stokes_gpu.log" | tail -40
    cp benchmarks/results/stokes_gpu_* "$OUT/" 2>/dev/null
    ;;
  *)
    echo "usage: $0 tests|kernels|stokes" >&2; exit 2
    ;;
esac
