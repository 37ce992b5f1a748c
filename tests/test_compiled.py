"""Numba's kernels: a fresh cache says once that they compile, a warm cache says nothing."""

import os
import subprocess
import sys

from tldr_gym.compiled import KERNEL_MODULES, NOTICE

# calls one small kernel twice (the second call is compiled already)
SCRIPT = """
import numpy as np
from tldr_gym.controllers.law_kernels import fallback_and_clip

for _ in range(2):
    out, fallbacks = np.zeros((2, 1)), np.zeros(2, dtype=np.int64)
    fallback_and_clip(np.array([[3.0], [np.nan]]), np.array([[0.5], [-0.5]]), np.array([1.0]), fallbacks, out)
assert out.tolist() == [[1.0], [-0.5]] and fallbacks.tolist() == [0, 1]
print("ok")
"""


def _run(cache_dir):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    return subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=600, env=env)


def test_a_cold_cache_says_once_that_the_kernels_compile_and_a_warm_one_is_silent(tmp_path):
    cold = _run(tmp_path)
    assert cold.returncode == 0 and cold.stdout.strip() == "ok", cold.stderr
    assert cold.stderr.count(NOTICE) == 1, cold.stderr
    assert any(tmp_path.rglob("*.nbi"))  # Numba cached the kernel where we pointed it
    warm = _run(tmp_path)
    assert warm.returncode == 0 and NOTICE not in warm.stderr, warm.stderr


def test_the_kernel_modules_are_the_ones_holding_kernels():
    import importlib

    from tldr_gym.compiled import _dispatchers

    for name in KERNEL_MODULES:
        assert _dispatchers(importlib.import_module(name)), name


def test_the_vector_kernels_cache_key_follows_step_core():
    # Numba keys the vector env's cached kernel on vector_kernels.py alone; the step core it
    # inlines is keyed by STEP_CORE_HASH, which an edit of step_core.py must update (the import
    # warns with the new value): a stale hash would make every process compile the kernel afresh
    import hashlib
    import inspect

    from tldr_gym.envs import step_core, vector_kernels

    current = hashlib.sha256(inspect.getsource(step_core).encode()).hexdigest()[:16]
    assert vector_kernels.STEP_CORE_HASH == current, f"set STEP_CORE_HASH = {current!r} in vector_kernels.py"
