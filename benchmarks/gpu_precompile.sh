#!/usr/bin/env bash
# Runs on the workstation (no GPU): compiles, for sm_90 (H100 and H200), every CUDA kernel that the parts of
# benchmarks/gpu_session.sh load, by running their CPU counterparts on tiny sizes under
# benchmarks/cuda_precompile.py, and packs the kernel cache without its sources into .gpu/cache.tar.xz
# (about 3.5 MB). Carry that file in the first device call; gpu_session.sh unpacks it into $WARP_CACHE_PATH.
#   bash benchmarks/gpu_precompile.sh [cache dir, default .gpucache (git-ignored)]
#   PARTS=w4 bash benchmarks/gpu_precompile.sh   # only what gpu_session.sh w4a / w4b load
#   PARTS=w6 bash benchmarks/gpu_precompile.sh   # only what gpu_session.sh w6a / w6b load
#   PARTS=w9 bash benchmarks/gpu_precompile.sh   # only what w9 adds (Galerkin levels, FSSA band)
#   PARTS=s7graph bash benchmarks/gpu_precompile.sh   # only gpu_step.py --parts graph and tests/test_graph*.py
# Only modules changed since the last run compile again (the cache is keyed by each kernel's hash).
set -euo pipefail
cd "$(dirname "$0")/.."
export WARP_CACHE_PATH=${1:-$PWD/.gpucache}
scratch=$(mktemp -d)
cp -a benchmarks/results "$scratch/results.keep"  # the CPU runs below write tables there: restored at the end
P="python3 benchmarks/cuda_precompile.py"
# the CPU/CUDA agreement tests: their CPU halves run, their CUDA halves fail here (no device). The whole suite
# (for `gpu_session.sh tests`) is out of reach: NVRTC spent over 17 min on one generic RK4-with-F kernel here.
restore_and_pack() {  # the results tables back as they were, the cache (without sources) into .gpu/cache.tar.xz
  rm -rf benchmarks/results && mv "$scratch/results.keep" benchmarks/results
  mkdir -p .gpu
  tar -C "$WARP_CACHE_PATH" -cf - --exclude="*.cu" --exclude="*.cpp" --exclude="*.o" . | xz -6 -T0 > .gpu/cache.tar.xz
  echo "wrote .gpu/cache.tar.xz ($(du -h .gpu/cache.tar.xz | cut -f1)) from $WARP_CACHE_PATH"
  rm -rf "$scratch"
}
if [ "${PARTS:-}" = "s7graph" ]; then  # session 7, issue 17: gpu_step.py --parts graph and tests/test_graph*.py
  $P script benchmarks/gpu_step.py --device cpu --quick --parts graph --out "$scratch" 2>&1 | grep cuda_precompile
  $P pytest -q -p no:cacheprovider tests/test_graph.py tests/test_graph_host_reads.py > "$scratch/graph.log" 2>&1 || true
  grep cuda_precompile "$scratch/graph.log"
  restore_and_pack
  exit 0
fi
if [ "${PARTS:-}" = "w9" ]; then  # what gpu_session.sh w9 / w10 load beyond w6 (Galerkin levels, FSSA band, debiased scatter)
  for cmd in "benchmarks/multisinker.py --device cpu --sphere-sizes 8 --sphere-means staircase --sphere-options [{},{\"coarse\":\"galerkin\"},{\"coarse\":\"galerkin_rt0\"}] --suffix _pre" \
             "benchmarks/multisinker.py --device cpu --methods multigrid,multigrid_rt0,multigrid_rt0_al3 --cases 3:8:2:1e6 --suffix _pre" \
             "benchmarks/free_surface.py --device cpu --part cost --cost-sizes 16 --cost-cases plain s9a cg band" \
             "benchmarks/thermal.py --device cpu --no-blankenbach --stage-cost --cost-2d 16 --cost-3d 8 --cost-steps 1 --cost-warmup 1 --results $scratch" \
             "benchmarks/thermal_2a_mic.py --device cpu --stokes scene --cells 8 --steps 3 --log-every 1 --tag _pre --variant nodes_debiased_w1=scatter:debiased;debias_weight:1;viscosity_laws_at:nodes"; do
    $P script $cmd 2>&1 | grep cuda_precompile
  done
  restore_and_pack
  exit 0
fi
if [ "${PARTS:-}" = "w6" ]; then  # what gpu_session.sh w6a / w6b load
  for cmd in "benchmarks/kernel_profile.py --device cpu --n 8" \
             "benchmarks/multisinker.py --device cpu --sphere-sizes 8 --suffix _pre" \
             "benchmarks/vcycle_bytes.py --device cpu --quick --solve-2d 16 --solve-3d 16" \
             "benchmarks/thermal.py --device cpu --no-blankenbach --stage-cost --cost-2d 16 --cost-3d 8 --cost-steps 1 --cost-warmup 1 --results $scratch" \
             "benchmarks/thermal.py --device cpu --cases 1c --cells 8,12 --continuation --max-steps 3 --window 2 --results $scratch" \
             "benchmarks/thermal.py --device cpu --no-blankenbach --busse 4 --max-steps 2 --window 2 --results $scratch" \
             "benchmarks/rheology.py --device cpu --cost --cost-cells 16 --cost-wall-limit 30 --schmeling-cells --label pre" \
             "benchmarks/schmeling.py --device cpu --cells 96 32 --until 0.3 --stokes multigrid" \
             "benchmarks/gpu_step.py --device cpu --quick --parts rk4 callables frame kinematic step e2e --out $scratch"; do
    $P script $cmd 2>&1 | grep cuda_precompile
  done
  rm -rf benchmarks/results && mv "$scratch/results.keep" benchmarks/results
  mkdir -p .gpu
  tar -C "$WARP_CACHE_PATH" -cf - --exclude="*.cu" --exclude="*.cpp" --exclude="*.o" . | xz -6 -T0 > .gpu/cache.tar.xz
  echo "wrote .gpu/cache.tar.xz ($(du -h .gpu/cache.tar.xz | cut -f1)) from $WARP_CACHE_PATH"
  rm -rf "$scratch"
  exit 0
fi
if [ "${PARTS:-}" = "w4" ]; then  # session 4's parts only (gpu_session.sh w4a, w4b)
  $P pytest -q -p no:cacheprovider tests/test_stokes_multisinker.py tests/test_pseudo_transient.py \
    tests/test_population.py tests/test_timestep.py -k "not debug" > "$scratch/w4.log" 2>&1 || true
  grep cuda_precompile "$scratch/w4.log"
  $P script benchmarks/thermal.py --device cpu --cells 8 --max-steps 3 --window 2 --results "$scratch" | grep cuda_precompile
  $P script benchmarks/markers.py --device cpu --gpu-cost --cells 16 --steps 2 --out "$scratch" | grep cuda_precompile
  $P script benchmarks/simulation_overhead.py --device cpu --cells 32 --steps 2 | grep cuda_precompile
  $P script examples/falling_block.py --device cpu --steps 2 --out "$scratch/fb" --cells 16 --stokes multigrid | grep cuda_precompile
  rm -rf benchmarks/results && mv "$scratch/results.keep" benchmarks/results
  mkdir -p .gpu
  tar -C "$WARP_CACHE_PATH" -cf - --exclude="*.cu" --exclude="*.cpp" . | xz -6 -T0 > .gpu/cache.tar.xz
  echo "wrote .gpu/cache.tar.xz ($(du -h .gpu/cache.tar.xz | cut -f1)) from $WARP_CACHE_PATH"
  rm -rf "$scratch"
  exit 0
fi
$P --pretend-cuda pytest -q -p no:cacheprovider tests -k agree > "$scratch/agree.log" 2>&1 || true
grep cuda_precompile "$scratch/agree.log"
$P script benchmarks/transfer.py --device cpu --sizes 8 --out "$scratch" | grep cuda_precompile
$P script benchmarks/stokes.py --gpu --device cpu --sizes 8 --pt-seconds 1 | grep cuda_precompile
$P script benchmarks/stokes.py --counts --device cpu --counts-2d 16 --counts-3d 8 --cap-seconds 1 --suffix _precompile | grep cuda_precompile
$P script benchmarks/stokes.py --device cpu --quick | grep cuda_precompile
$P script benchmarks/model_stages.py --device cpu --sizes2d 16 --sizes3d 8 --steps 2 --out "$scratch" | grep cuda_precompile
$P script benchmarks/gram_schmidt_dots.py --device cpu --n 5000 --out "$scratch" | grep cuda_precompile
rm -rf benchmarks/results && mv "$scratch/results.keep" benchmarks/results
mkdir -p .gpu
tar -C "$WARP_CACHE_PATH" -cf - --exclude="*.cu" --exclude="*.cpp" . | xz -6 -T0 > .gpu/cache.tar.xz
echo "wrote .gpu/cache.tar.xz ($(du -h .gpu/cache.tar.xz | cut -f1)) from $WARP_CACHE_PATH"
rm -rf "$scratch"
