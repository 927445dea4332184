"""benchmarks/cuda_precompile.py: a kernel loaded on the CPU gets a CUBIN under the name a CUDA load looks for."""

import os
import sys

import numpy as np
import pytest
import warp as wp
from warp._src import context as _context

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))


def _nvrtc() -> bool:
    return bool(getattr(_context.runtime, "nvrtc_supported_archs", None)) and 90 in _context.runtime.nvrtc_supported_archs


@wp.kernel(module="unique")
def _double(a: wp.array(dtype=wp.float64)):
    i = wp.tid()
    a[i] = a[i] * wp.float64(2.0)


@pytest.mark.skipif(not _nvrtc(), reason="needs Warp's NVRTC with sm_90")
def test_cpu_load_leaves_the_cubin_a_cuda_load_would_find(tmp_path, monkeypatch):
    import cuda_precompile

    monkeypatch.setattr(wp.config, "kernel_cache_dir", str(tmp_path))
    module = _double.module
    module.mark_modified()  # forget any executable built against another cache
    original = _context.Module.load
    tally = cuda_precompile.install(arch=90)
    try:
        a = wp.array(np.arange(4.0), dtype=wp.float64, device="cpu")
        wp.launch(_double, dim=4, inputs=[a], device="cpu")
        np.testing.assert_array_equal(a.numpy(), [0.0, 2.0, 4.0, 6.0])
    finally:
        tally["uninstall"]()
    assert _context.Module.load is original and tally["compiled"] == 1
    # what Module.load(cuda) looks for: <cache>/<module id>/<id>.sm90.cubin, with the module's block_dim
    block_dim = module.options["block_dim"]
    directory = tmp_path / module.get_module_identifier(block_dim)
    name = module._get_compile_output_name(None, 90, use_ptx=False, block_dim=block_dim)
    assert (directory / name).is_file() and (directory / module._get_meta_name(block_dim=block_dim)).is_file()
    assert name.endswith(".sm90.cubin")
