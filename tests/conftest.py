"""Shared test configuration: keep torch/BLAS to one thread per worker so `-n 2` uses 2 cores."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

try:  # pragma: no cover - torch is a hard dependency, but keep collection robust
    import torch

    torch.set_num_threads(1)
except ImportError:
    pass

# fixtures shared across test folders (tests/ is on the path: pyproject [tool.pytest.ini_options] pythonpath)
pytest_plugins = ["synthetic_clips"]
