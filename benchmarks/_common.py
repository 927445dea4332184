"""Helpers shared by the benchmarks: timing with warm-up and device sync, and result metadata."""

from __future__ import annotations

import datetime
import json
import os
import platform
import hashlib
import subprocess
import time
from pathlib import Path

import numpy as np
import warp as wp


ROOT = Path(__file__).resolve().parents[1]


def load_scene(name: str):
    """The example ``examples/<name>.py`` as a module, loaded by path (benchmarks/ has scripts of the
    same names, so a plain import would find those)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"warpmic_scene_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def source_tree_hash(package: Path) -> str:
    """A short sha256 of the package's .py files (names and contents): names the code that ran even where a
    copied checkout's git metadata is stale (the GPU machine's copy reports an older HEAD)."""
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(str(path.relative_to(package)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:10]


def source_version() -> str:
    """The git commit of the checkout ('+dirty' with local changes under warpmic/) and the package's tree hash,
    or where warpmic came from."""
    import warpmic

    package = Path(warpmic.__file__).resolve().parent
    if package != ROOT / "warpmic":
        return f"imported from {package}"
    return f"{_git_version()} (tree {source_tree_hash(package)})"


def _git_version() -> str:
    try:
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "warpmic"], capture_output=True,
                               text=True).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def metadata(device) -> dict:
    device = wp.get_device(device)
    return {
        "device": str(device),
        "device_name": device.name if device.is_cuda else cpu_model(),
        "source": source_version(),
        "warp": wp.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "host": platform.node(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def timed(fn, device, *, repeat: int = 5, inner: int = 10, warmup: int = 2) -> float:
    """Median seconds per call of ``fn`` over ``repeat`` batches of ``inner`` calls, after warm-up."""
    for _ in range(warmup):
        fn()
    wp.synchronize_device(device)
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        wp.synchronize_device(device)
        samples.append((time.perf_counter() - t0) / inner)
    return float(np.median(samples))


def copy_bandwidth(device, nbytes: int = 1 << 30) -> float:
    """Device-to-device copy rate [B/s], counting bytes read plus bytes written."""
    n = nbytes // 4
    a = wp.full(n, 1.0, dtype=wp.float32, device=device)
    b = wp.empty(n, dtype=wp.float32, device=device)
    seconds = timed(lambda: wp.copy(b, a), device, repeat=5, inner=10)
    return 2.0 * n * 4 / seconds


def device_tag(meta: dict) -> str:
    """A file-name part for the device: 'cpu', or the GPU's name with underscores."""
    if meta["device"] == "cpu":
        return "cpu"
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in meta["device_name"])


def write_table(stem: str, rows: list[dict], meta: dict, fieldnames: list[str] | None = None) -> None:
    """``stem.csv`` (a ``#`` header of ``meta``, then the rows) and ``stem.json`` (meta and rows)."""
    import csv

    os.makedirs(os.path.dirname(stem) or ".", exist_ok=True)
    with open(stem + ".csv", "w", newline="") as f:
        f.write("".join(f"# {k}: {v}\n" for k, v in meta.items()))
        w = csv.DictWriter(f, fieldnames=fieldnames or list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    write_json(stem + ".json", {"meta": meta, "rows": rows})
    print(f"wrote {stem}.csv/.json")


def write_json(path: str, payload: dict) -> None:
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w") as f:
        json.dump(payload, f, indent=2)
