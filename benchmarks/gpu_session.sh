#!/usr/bin/env bash
# The GPU machine's part of a session, in two calls that each fit one 10-minute device call:
#   bash benchmarks/gpu_session.sh a [seconds]   # CPU/CUDA agreement tests (kinematic 2D/3D, dynamic model), marker kernels
#   bash benchmarks/gpu_session.sh stages [s]    # per-stage model times
#   bash benchmarks/gpu_session.sh b [seconds]   # Stokes: T_eff, sinking sphere to 1e-8 per method, the time-loop solve
#   bash benchmarks/gpu_session.sh c [seconds]   # Stokes iteration counts 256²…1024², 32³…256³
#   bash benchmarks/gpu_session.sh all [seconds] # a and b shortened into one call
#   bash benchmarks/gpu_session.sh tests         # every CUDA-parametrised test (longer: compiles every kernel)
#   bash benchmarks/gpu_session.sh w4a [seconds] # multi-sinkers, sphere iteration growth, APT (session 4)
#   bash benchmarks/gpu_session.sh w4b [seconds] # population-control cost, Blankenbach 1a, main job cold/warm, overhead
#   bash benchmarks/gpu_session.sh w5a [seconds] # session 5: GPU step (issue 17), sphere reference, mixed precision, APT
#   bash benchmarks/gpu_session.sh w5b [seconds] # session 5: heat (1b/1c, stage cost, Busse), rheology, free surface
#   bash benchmarks/gpu_session.sh w6a|w6b [s]   # session 6: the two calls of the lead's GPU run (see the parts)
#   bash benchmarks/gpu_session.sh w8one [s]     # session 8: one call for issues 11, 13, 16 (heat, FSSA cost, sphere growth)
#   bash benchmarks/gpu_session.sh w12 [s]       # session 12: 3D 8 sinkers ± RT0 ± coarse-level corrections (to 256³), 2a MIC 128², stage cost
#   bash benchmarks/gpu_session.sh w11 [s]       # session 11: 3D 8 sinkers ± RT0 ± inner tolerance, 2a MIC 128² (scene's cycle), stage cost
#   bash benchmarks/gpu_session.sh w10 [s]       # session 10: sphere ± Galerkin, 2a MIC 128² (nodes), stage cost, FSSA cost
#   bash benchmarks/gpu_session.sh w9 [s]        # session 9: sphere ± Galerkin, thermal stage cost, FSSA cost
#   bash benchmarks/gpu_session.sh w7 [s]        # session 7: FSSA cost, MPI tests on CUDA ranks (carry .gpu/mpi wheels)
# Expects warp staged by .gpu/stage.sh (PYTHONPATH=$PWD:/tmp/site) and $OUT for the results; all
# output goes to $OUT/session_<part>.log, tables to $OUT (at most 8 files come back per call).
# The CPU compiler (warp-clang.so) is not part of the staged wheel: .gpu/warp-clang.so.xz, when carried,
# is unpacked so that CPU kernels (the agreement tests) build there too.
# Kernels compiled ahead of time on the workstation (bash benchmarks/gpu_precompile.sh: CUBINs for sm_90 without
# their sources) come as .gpu/cache.tar.xz and are unpacked into $WARP_CACHE_PATH; every module the GPU machine still
# had to compile leaves its .cu source there, so the log counts them.
set -u
OUT=${OUT:-out/gpu}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
if [ -f .gpu/warp-clang.so.xz ] && [ ! -f /tmp/site/warp/bin/warp-clang.so ]; then
  xz -dc .gpu/warp-clang.so.xz > /tmp/site/warp/bin/warp-clang.so
fi
if [ -n "${WARP_CACHE_PATH:-}" ] && [ -f .gpu/cache.tar.xz ] && [ ! -d "$WARP_CACHE_PATH/1.19.0" ]; then
  mkdir -p "$WARP_CACHE_PATH" && tar -C "$WARP_CACHE_PATH" -xJf .gpu/cache.tar.xz
fi
compiled_here() { find "${WARP_CACHE_PATH:-/nonexistent}" -name "*.cu" 2>/dev/null | wc -l; }
LIMIT=${2:-540}
# issue 11's GPU pair (sessions 11-12): 2a by markers at 128² with the thermal-convection scene's cycle for $2 s of
# stepping (tag $1), then the thermal stage cost against the Stokes solve
heat_2a_128() {
  timeout $(( 2 * $(left) / 3 )) python3 benchmarks/thermal_2a_mic.py --device cuda --stokes scene --cells 128 --steps 100000 \
    --log-every 100 --max-seconds "$2" --tag "$1" \
    --start-file benchmarks/results/thermal_2a_eulerian_cpu_float64_2026-12-16_s8_order4_128_128_T.npz \
    --variant s11_scene='scatter:debiased;debias_weight:1;viscosity_laws_at:nodes;diffusion_order:4;wall_relaxation:true;buoyancy:nodes' 2>&1 | tee -a "$LOG" | tail -8
  timeout $(( $(left) - 15 )) python benchmarks/thermal.py --device cuda --no-blankenbach --stage-cost 2>&1 | tee -a "$LOG" | tail -6
}

LOG="$OUT/session_${1:-none}.log"
start=$(date +%s)
left() { echo $((LIMIT - ($(date +%s) - start))); }
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.sm,clocks.max.sm --format=csv >> "$LOG" 2>&1
case "${1:-}" in
  a)
    # the agreement tests compile their CPU and CUDA kernels first (about 2 min cold on the H100; carry a
    # warm WARP_CACHE_PATH to save the CPU half)
    timeout $((LIMIT / 2)) python -m pytest -q -p no:cacheprovider tests -k "agree" -rs 2>&1 | tee -a "$LOG" | tail -4
    timeout $(( $(left) - 10 )) python benchmarks/transfer.py --sizes 128 256 --out "$OUT" 2>&1 | grep -v "^Warp\|^   \|^wrote" | tee -a "$LOG"
    ;;
  stages)  # per-stage model times (2D 1024², 3D 128³, f32/f64), more steps than the first H100 run
    timeout $(( $(left) - 10 )) python benchmarks/model_stages.py --device cuda --steps 6 --out "$OUT" 2>&1 | tee -a "$LOG" | tail -14
    ;;
  b)
    timeout $(( $(left) - 10 )) python benchmarks/stokes.py --gpu --sizes "${SIZES:-128,256}" --pt-seconds "${PT_SECONDS:-15}" 2>&1 | tee -a "$LOG" | tail -30
    cp benchmarks/results/stokes_gpu_* "$OUT/" 2>/dev/null
    ;;
  c)  # iteration counts to rtol 1e-8, sinking block, contrasts 1, 1e3, 1e6 (the CPU table stops at 512² / 32³)
    timeout $(( 2 * $(left) / 3 )) python benchmarks/stokes.py --counts --counts-2d 256,512,1024 --counts-3d 32,64,128,256 \
      --pt-seconds "${PT_SECONDS:-15}" 2>&1 | tee -a "$LOG" | tail -30
    timeout $(( $(left) - 10 )) python benchmarks/stokes.py --gpu --sweep --sizes 64 --pt-seconds 5 2>&1 | tee -a "$LOG" | tail -10
    cp benchmarks/results/stokes_counts_cuda* "$OUT/" 2>/dev/null
    ;;
  all)  # a and b in one call, each piece shortened (when device time allows one call only)
    timeout 120 python -m pytest -q -p no:cacheprovider tests -k "agree" -rs 2>&1 | tee -a "$LOG" | tail -4
    timeout 90 python benchmarks/transfer.py --sizes 128 256 --out "$OUT" 2>&1 | grep -v "^Warp\|^   " | tee -a "$LOG"
    timeout $(( $(left) / 2 )) python benchmarks/stokes.py --gpu --sizes 128,256 --pt-seconds 8 2>&1 | tee -a "$LOG" | tail -12
    cp benchmarks/results/stokes_gpu_* "$OUT/" 2>/dev/null
    timeout $(( $(left) - 10 )) python benchmarks/model_stages.py --device cuda --steps 2 --out "$OUT" 2>&1 | tee -a "$LOG" | tail -14
    ;;
  w4a)  # session 4: the many-body multigrid default (multi-sinkers, sphere growth) and APT on the GPU
    timeout $(( LIMIT * 11 / 20 )) python benchmarks/multisinker.py --device cuda --gpu 2>&1 | tee -a "$LOG" | tail -40
    timeout $(( LIMIT / 6 )) python benchmarks/multisinker.py --device cuda --sphere-sizes 32,64,128,256 --suffix _sphere 2>&1 | tee -a "$LOG" | tail -8
    timeout $(( $(left) - 15 )) python benchmarks/pseudo_transient.py --device cuda --seconds 60 2>&1 | tee -a "$LOG" | tail -25
    tar -C benchmarks/results -cf "$OUT/results_w4a.tar" $(cd benchmarks/results && ls | grep -E "multisinker_.*(NVIDIA|cuda)|pseudo_transient_.*(NVIDIA|cuda)")
    ;;
  w4b)  # session 4: population-control cost, Blankenbach 1a, the main job cold and warm, simulation overhead
    timeout 100 python benchmarks/markers.py --device cuda --gpu-cost 2>&1 | tee -a "$LOG" | tail -12
    timeout 170 python benchmarks/thermal.py --device cuda --cases 1a --cells 32,64,128 2>&1 | tee -a "$LOG" | tail -15
    C=$(mktemp -d)
    for run in cold warm; do
      begin=$(date +%s%N)
      WARP_CACHE_PATH=$C timeout 150 python -m warpmic run falling-block --device cuda --out /tmp/fb_$run 2>&1 | tail -2 | tee -a "$LOG"
      echo "main job $run: $(( ($(date +%s%N) - begin) / 1000000 )) ms wall" | tee -a "$LOG"
    done
    timeout $(( $(left) - 15 )) python benchmarks/simulation_overhead.py --device cuda --cells 1024 --steps 20 2>&1 | tee -a "$LOG" | tail -8
    tar -C benchmarks/results -cf "$OUT/results_w4b.tar" $(cd benchmarks/results && ls | grep -E "(markers_gpu_cost|thermal_|simulation_overhead_).*(NVIDIA|cuda)")
    ;;
  w5a)  # session 5's commands for issues 16 and 17 (each engineer's estimate in the comment)
    timeout $(( LIMIT * 2 / 5 )) python benchmarks/gpu_step.py --device cuda 2>&1 | tee -a "$LOG" | tail -30          # ~2 min warm
    timeout $(( LIMIT / 5 )) python benchmarks/sphere_reference.py --device cuda --sizes 32,48,64,96,128,192,256 --means harmonic,staircase 2>&1 | tee -a "$LOG" | tail -12  # ~2 min
    timeout $(( LIMIT / 6 )) python benchmarks/multisinker.py --device cuda --sphere-sizes 32,64,128,256 \
      --sphere-options '[{}, {"precision": "mixed"}]' --suffix _sphere_s5 2>&1 | tee -a "$LOG" | tail -8                 # ~1 min
    timeout $(( $(left) - 15 )) python benchmarks/pseudo_transient.py --device cuda --seconds 60 2>&1 | tee -a "$LOG" | tail -20  # ~2 min
    tar -C benchmarks/results -cf "$OUT/results_w5a.tar" $(cd benchmarks/results && ls | grep -E "(gpu_step|sphere_reference|multisinker|pseudo_transient)_.*(NVIDIA|cuda)")
    ;;
  w5b)  # session 5's commands for issues 11, 12 and 13
    timeout 100 python benchmarks/thermal.py --device cuda --no-blankenbach --stage-cost 2>&1 | tee -a "$LOG" | tail -6   # ~40 s
    timeout 150 python benchmarks/thermal.py --device cuda --cases 1b,1c --cells 32,64,128 --continuation --max-seconds 45 2>&1 | tee -a "$LOG" | tail -12
    timeout 120 python benchmarks/free_surface.py --device cuda --part cost 2>&1 | tee -a "$LOG" | tail -8              # ~1-2 min
    timeout $(( $(left) - 15 )) python benchmarks/rheology.py --device cuda --cells 128 256 1024 2>&1 | tee -a "$LOG" | tail -12  # 2-4 min
    tar -C benchmarks/results -cf "$OUT/results_w5b.tar" $(cd benchmarks/results && ls | grep -E "(thermal|free_surface|rheology|shear_band)_.*(NVIDIA|cuda)")
    ;;
  w6a)  # session 6, first call: heat (stage cost, 1c, 2a, Busse), rheology (1024² step cost, Schmeling)
    timeout 75 python benchmarks/thermal.py --device cuda --no-blankenbach --stage-cost 2>&1 | tee -a "$LOG" | tail -6
    timeout 140 python benchmarks/rheology.py --device cuda --cost --cost-cells 1024 --cost-wall-limit 90 --schmeling-cells --label gpu1024 2>&1 | tee -a "$LOG" | tail -12
    timeout 160 python benchmarks/schmeling.py --device cuda --cells 512 128 --until 50 --courant 0.5 --wall-limit 140 2>&1 | tee -a "$LOG" | tail -6
    timeout 80 python benchmarks/thermal.py --device cuda --cases 1c --cells 128,256 --continuation --steady 1e-3 --max-seconds 30 \
      --start-file benchmarks/results/thermal_1c_eulerian_cpu_float64_2026-12-16_128_T.npz --tag _gpu_from_eulerian 2>&1 | tee -a "$LOG" | tail -8
    # 2a (η averaged geometrically, the scene's default since session 7): 64² then 128² from it, windows of ≥ 0.004 model time
    timeout 100 python benchmarks/thermal.py --device cuda --cases 2a --cells 64,128 --continuation --steady 1e-3 --span 0.004 --max-seconds 40 \
      --start-file benchmarks/results/thermal_2a_eulerian_cpu_float64_2026-12-16_64_T.npz --tag _gpu_from_eulerian 2>&1 | tee -a "$LOG" | tail -6
    timeout $(( $(left) - 12 )) python benchmarks/thermal.py --device cuda --no-blankenbach --busse 32 --busse-start continuation --busse-span 0.15 \
      --steady 1e-3 --max-seconds 70 --tag _gpu --busse-start-file benchmarks/results/thermal_busse1a_eulerian_cpu_float64_2026-12-16_24_T.npz 2>&1 | tee -a "$LOG" | tail -6
    tar -C benchmarks/results -cf "$OUT/results_w6a.tar" $(cd benchmarks/results && ls | grep -E "(thermal|rheology|schmeling)_.*(NVIDIA|cuda)")
    ;;
  w6b)  # session 6, second call: issue 16 sphere growth to 256³, issue 17 (kernel profile, V-cycle bytes, GPU step)
    timeout 60 python benchmarks/multisinker.py --device cuda --sphere-sizes 32,64,128,256 --suffix _sphere_s6 2>&1 | tee -a "$LOG" | tail -8
    timeout 45 python benchmarks/kernel_profile.py --device cuda --n 256 2>&1 | tee -a "$LOG" | tail -30
    timeout 100 python benchmarks/vcycle_bytes.py --device cuda 2>&1 | tee -a "$LOG" | tail -30
    timeout $(( $(left) - 12 )) python benchmarks/gpu_step.py --device cuda --parts rk4 step e2e kinematic frame callables 2>&1 | tee -a "$LOG" | tail -30
    tar -C benchmarks/results -cf "$OUT/results_w6b.tar" $(cd benchmarks/results && ls | grep -E "(kernel_profile|gpu_step|vcycle_bytes|multisinker)_.*(NVIDIA|cuda)")
    ;;
  w7one)  # session 7, when device time allows one full call only: the highest-value pieces of w6a and w6b
    timeout 70 python benchmarks/thermal.py --device cuda --no-blankenbach --stage-cost 2>&1 | tee -a "$LOG" | tail -6
    timeout 60 python benchmarks/multisinker.py --device cuda --sphere-sizes 32,64,128,256 --suffix _sphere_s6 2>&1 | tee -a "$LOG" | tail -8
    timeout 100 python benchmarks/rheology.py --device cuda --cost --cost-cells 1024 --cost-wall-limit 60 --schmeling-cells --label gpu1024 2>&1 | tee -a "$LOG" | tail -12
    timeout 90 python benchmarks/vcycle_bytes.py --device cuda 2>&1 | tee -a "$LOG" | tail -30
    timeout $(( $(left) - 80 )) python benchmarks/gpu_step.py --device cuda --parts rk4 step e2e 2>&1 | tee -a "$LOG" | tail -30
    timeout $(( $(left) - 10 )) python benchmarks/free_surface.py --device cuda --part cost 2>&1 | tee -a "$LOG" | tail -8
    tar -C benchmarks/results -cf "$OUT/results_w7one.tar" $(cd benchmarks/results && ls | grep -E "(thermal|rheology|multisinker|vcycle_bytes|gpu_step|free_surface)_.*(NVIDIA|cuda)")
    ;;
  w8one)  # session 8, one full call for the open issues 11 (heat), 13 (free surface), 16 (Stokes)
    timeout 60 python benchmarks/thermal.py --device cuda --no-blankenbach --stage-cost 2>&1 | tee -a "$LOG" | tail -6
    timeout 60 python benchmarks/multisinker.py --device cuda --sphere-sizes 32,64,128,256 --suffix _sphere_s8 2>&1 | tee -a "$LOG" | tail -8
    timeout 150 python benchmarks/free_surface.py --device cuda --part cost --cost-sizes 64 128 256 2>&1 | tee -a "$LOG" | tail -8
    timeout 90 python benchmarks/thermal.py --device cuda --cases 2a --cells 64,128 --continuation --steady 1e-3 --span 0.004 --max-seconds 35 \
      --start-file benchmarks/results/thermal_2a_eulerian_cpu_float64_2026-12-16_s8_order4_64_T.npz --tag _gpu_from_eulerian_o4 2>&1 | tee -a "$LOG" | tail -6
    timeout 60 python benchmarks/thermal.py --device cuda --cases 1c --cells 128,256 --continuation --steady 1e-3 --max-seconds 22 \
      --start-file benchmarks/results/thermal_1c_eulerian_cpu_float64_2026-12-16_s8_order4_128_T.npz --tag _gpu_from_eulerian_o4 2>&1 | tee -a "$LOG" | tail -8
    timeout 70 python benchmarks/thermal.py --device cuda --no-blankenbach --busse 32 --busse-start continuation --busse-span 0.15 \
      --steady 1e-3 --max-seconds 50 --tag _gpu --busse-start-file benchmarks/results/thermal_busse1a_eulerian_cpu_float64_2026-12-16_24_T.npz 2>&1 | tee -a "$LOG" | tail -6
    timeout $(( $(left) - 10 )) python benchmarks/free_surface.py --device cuda --part case2 --cells 84 240 --dt-cap 50 --wall-limit $(( $(left) - 30 )) 2>&1 | tee -a "$LOG" | tail -8
    tar -C benchmarks/results -cf "$OUT/results_w8one.tar" $(cd benchmarks/results && ls | grep -E "(thermal|multisinker|free_surface)_.*(NVIDIA|cuda)")
    ;;
  w12)  # session 12: 3D 8 sinkers default / RT0 / RT0 + coarse-level corrections 32³-128³ (+256³), 2a MIC 128² (11), stage cost (11)
    timeout $(( 9 * $(left) / 20 )) python benchmarks/multisinker.py --device cuda --methods multigrid_rediscretised,multigrid_rt0,multigrid \
      --cases 3:32:8:1e6,3:64:8:1e6,3:128:8:1e6 --restart 48 --suffix _s12_gpu 2>&1 | tee -a "$LOG" | tail -10
    timeout $(( 2 * $(left) / 5 )) python benchmarks/multisinker.py --device cuda --methods multigrid \
      --cases 3:256:8:1e6 --restart 32 --suffix _s12_gpu256 2>&1 | tee -a "$LOG" | tail -4
    heat_2a_128 _s12_gpu_128 80
    tar -C benchmarks/results -cf "$OUT/results_w12.tar" $(cd benchmarks/results && ls | grep -E "(thermal|multisinker)_.*(NVIDIA|cuda)")
    ;;
  w11)  # session 11: 3D 8 sinkers default / RT0 / RT0 + inner tolerance (16; also runs the refactored graph path), 2a MIC 128² with the scene's cycle (11), stage cost (11)
    timeout $(( 2 * $(left) / 5 )) python benchmarks/multisinker.py --device cuda --methods multigrid,multigrid_rt0,multigrid_rt0_tol2 \
      --cases 3:32:8:1e6,3:64:8:1e6,3:128:8:1e6 --restart 48 --suffix _s11_gpu 2>&1 | tee -a "$LOG" | tail -8
    heat_2a_128 _s11_gpu_128 100
    tar -C benchmarks/results -cf "$OUT/results_w11.tar" $(cd benchmarks/results && ls | grep -E "(thermal|multisinker)_.*(NVIDIA|cuda)")
    ;;
  w10)  # session 10: sphere ± Galerkin (multilinear / RT0) and 3D 8 sinkers ± RT0 (+ AL) (16), 2a MIC 128² with the law at the nodes and the stage cost (11), FSSA cost (13)
    timeout 150 python benchmarks/multisinker.py --device cuda --sphere-sizes 32,64,128 --sphere-means staircase \
      --sphere-options '[{}, {"coarse": "galerkin"}, {"coarse": "galerkin_rt0"}]' --sphere-cost --suffix _galerkin_rt0_s10 2>&1 | tee -a "$LOG" | tail -10
    timeout 140 python benchmarks/multisinker.py --device cuda --methods multigrid,multigrid_rt0,multigrid_rt0_al3 \
      --cases 3:32:8:1e6,3:64:8:1e6,3:128:8:1e6 --restart 48 --suffix _rt0_s10 2>&1 | tee -a "$LOG" | tail -8
    timeout 150 python3 benchmarks/thermal_2a_mic.py --device cuda --stokes scene --cells 128 --steps 100000 \
      --log-every 100 --max-seconds 120 --tag _s10_gpu_128 \
      --start-file benchmarks/results/thermal_2a_eulerian_cpu_float64_2026-12-16_s8_order4_128_128_T.npz \
      --variant nodes_debiased_w1='scatter:debiased;debias_weight:1;viscosity_laws_at:nodes' 2>&1 | tee -a "$LOG" | tail -8
    timeout 70 python benchmarks/thermal.py --device cuda --no-blankenbach --stage-cost 2>&1 | tee -a "$LOG" | tail -6
    timeout $(( $(left) - 15 )) python benchmarks/free_surface.py --device cuda --part cost --cost-sizes 64 128 256 2>&1 | tee -a "$LOG" | tail -8
    tar -C benchmarks/results -cf "$OUT/results_w10.tar" $(cd benchmarks/results && ls | grep -E "(thermal|multisinker|free_surface)_.*(NVIDIA|cuda)")
    ;;
  w9)  # session 9, one call for the open issues: sphere growth with/without Galerkin (16), stage cost (11), FSSA cost (13)
    timeout 170 python benchmarks/multisinker.py --device cuda --sphere-sizes 32,64,128 --sphere-means staircase \
      --sphere-options '[{}, {"coarse": "galerkin"}]' --sphere-cost --suffix _galerkin_s9 2>&1 | tee -a "$LOG" | tail -10
    timeout 70 python benchmarks/thermal.py --device cuda --no-blankenbach --stage-cost 2>&1 | tee -a "$LOG" | tail -6
    timeout $(( $(left) - 15 )) python benchmarks/free_surface.py --device cuda --part cost --cost-sizes 64 128 256 2>&1 | tee -a "$LOG" | tail -8
    tar -C benchmarks/results -cf "$OUT/results_w9.tar" $(cd benchmarks/results && ls | grep -E "(thermal|multisinker|free_surface)_.*(NVIDIA|cuda)")
    ;;
  w8short)  # session 8, a short call when little device time is left: FSSA cost (13), sphere with edge blocks (16), stage cost (11)
    timeout 150 python benchmarks/free_surface.py --device cuda --part cost --cost-sizes 64 128 256 2>&1 | tee -a "$LOG" | tail -8
    timeout 70 python benchmarks/multisinker.py --device cuda --sphere-sizes 32,64,96,128 --sphere-means staircase --suffix _sphere_s8 2>&1 | tee -a "$LOG" | tail -8
    timeout $(( $(left) - 10 )) python benchmarks/thermal.py --device cuda --no-blankenbach --stage-cost 2>&1 | tee -a "$LOG" | tail -6
    tar -C benchmarks/results -cf "$OUT/results_w8short.tar" $(cd benchmarks/results && ls | grep -E "(thermal|multisinker|free_surface)_.*(NVIDIA|cuda)")
    ;;
  w7)  # session 7, appended to a call: FSSA cost (issue 13) and the MPI tests on CUDA ranks sharing the one GPU (issues 14/15)
    timeout 90 python benchmarks/free_surface.py --device cuda --part cost 2>&1 | tee -a "$LOG" | tail -8
    if ls .gpu/mpi/*.whl >/dev/null 2>&1; then
      python -m pip install -q --no-index --no-deps --no-compile --target /tmp/mpi .gpu/mpi/*.whl 2>&1 | tail -2
      export PYTHONPATH=$PYTHONPATH:/tmp/mpi PATH=/tmp/mpi/bin:$PATH
      WARPMIC_MPI_DEVICE=cuda timeout $(( $(left) - 10 )) python -m pytest -q -p no:cacheprovider tests/test_mpi.py -rs \
        -k "halo_exchange.py-2 or stokes_multigrid.py-2 or model_falling_block.py-2" 2>&1 | tee -a "$LOG" | tail -8
    fi
    tar -C benchmarks/results -cf "$OUT/results_w7.tar" $(cd benchmarks/results && ls | grep -E "free_surface_.*(NVIDIA|cuda)")
    ;;
  tests)
    timeout "$LIMIT" python -m pytest -q -p no:cacheprovider tests -k "cuda" 2>&1 | tee -a "$LOG" | tail -15
    ;;
  *)
    echo "usage: $0 a|stages|b|c|all|w4a|w4b|w5a|w5b|w6a|w6b|w7|w7one|w8one|w8short|w9|w10|tests [seconds]" >&2; exit 2
    ;;
esac
echo "part ${1:-} done in $(( $(date +%s) - start )) s; CUDA modules compiled on this machine so far: $(compiled_here)" | tee -a "$LOG"
