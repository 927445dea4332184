"""Compile the CUDA kernels ahead of time on a machine without a GPU (device time is scarce, NVRTC is not).

Every warpmic kernel lives in its own Warp module (``module="unique"``), so a module's hash — the name
of its cache entry — depends on that kernel alone, not on what ran before it. This tool watches the
kernels a CPU run loads and compiles each one for an ``sm_<arch>`` CUBIN into the same kernel cache;
a CUDA run of the same code pointed at that cache (``WARP_CACHE_PATH``) then loads them instead of
compiling them (minutes on the H100 machine for the agreement tests and the fused RK4 with F).

    python benchmarks/cuda_precompile.py pytest -q tests            # every kernel the suite loads
    python benchmarks/cuda_precompile.py --pretend-cuda pytest -q tests -k agree   # the agreement tests' kernels
    python benchmarks/cuda_precompile.py script benchmarks/transfer.py --sizes 8 --device cpu

Options go before the sub-command: ``--arch 90`` (H100 and H200), ``--ptx`` (PTX instead of CUBIN; Warp
picks CUBIN when the driver is older than its toolkit, as on the H100 machine: driver 580 = CUDA 13.0,
toolkit 13.4). Set ``WARP_CACHE_PATH`` to the cache that travels to the GPU machine.
"""

import argparse
import os
import runpy
import sys
import time

import warp as wp
from warp._src import context as _context


def install(arch: int = 90, use_ptx: bool = False) -> dict:
    """Wrap ``Module.load``: after each CPU load, compile that module for CUDA ``arch`` as well.
    Returns the tally (``modules`` seen, ``compiled``, ``seconds``) and, under ``"uninstall"``, the
    function that puts ``Module.load`` back."""
    original = _context.Module.load
    done: dict = {"modules": set(), "seconds": 0.0, "compiled": 0}

    def uninstall() -> None:
        _context.Module.load = original

    done["uninstall"] = uninstall

    def load(self, device, block_dim=None, *args, **kwargs):
        result = original(self, device, block_dim, *args, **kwargs)
        if _context.runtime.get_device(device).is_cpu:
            key = (self.name, self.get_module_hash(self.options["block_dim"]))
            if key not in done["modules"]:
                done["modules"].add(key)
                start = time.perf_counter()
                # the module's own block_dim (256 unless set), which a CUDA launch uses
                compiled = self._compile(None, None, output_arch=arch, use_ptx=use_ptx,
                                         options=self.resolve_options(wp.config, block_dim=self.options["block_dim"]))
                done["seconds"] += time.perf_counter() - start
                done["compiled"] += bool(compiled)
        return result

    _context.Module.load = load
    return done


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arch", type=int, default=90)
    parser.add_argument("--ptx", action="store_true")
    parser.add_argument("--pretend-cuda", action="store_true",
                        help="report a CUDA device, so that CUDA-only tests (the CPU/CUDA agreement tests) run their CPU half; "
                             "their CUDA half then fails here, which is expected")
    parser.add_argument("what", choices=("pytest", "script"))
    parser.add_argument("rest", nargs=argparse.REMAINDER)
    args = parser.parse_args()
    wp.init()
    done = install(args.arch, args.ptx)
    if args.pretend_cuda:
        wp.is_cuda_available = lambda: True
    rc = 0
    try:
        if args.what == "pytest":
            import pytest

            rc = int(pytest.main(args.rest))
        else:
            sys.argv = args.rest
            sys.path.insert(0, os.path.dirname(os.path.abspath(args.rest[0])))
            runpy.run_path(args.rest[0], run_name="__main__")
    finally:
        print(f"cuda_precompile: {len(done['modules'])} modules seen, {done['compiled']} compiled for sm_{args.arch} "
              f"in {done['seconds']:.0f} s, cache {wp.config.kernel_cache_dir}", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
