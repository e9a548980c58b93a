"""Which pyproject extra provides each optional dependency, for naming it when it is missing.

Optional dependencies are imported with ``core.errors.require`` inside the function that needs
them, or at the top of a module that cannot work without them (docs/architecture.md, "Imports");
`contactflow` imports only the module of the verb it runs and turns a missing one into
``MissingDependencyError`` naming the extra (``cli/main.py``).
"""

from __future__ import annotations

EXTRAS = {
    "diffusers": "model", "transformers": "model", "accelerate": "model", "peft": "model", "ftfy": "model",
    "pybullet": "sim", "pybullet_data": "sim", "trimesh": "sim", "yourdfpy": "sim",
    "skimage": "metrics", "ray": "distributed", "rerun": "viz", "h5py": "readers",
}
"""Top-level import name -> the extra of ``pip install 'contactflow[EXTRA]'`` that provides it."""


def extra_of(module: str) -> str | None:
    """The extra that provides top-level module ``module`` (None if it is not optional)."""
    return EXTRAS.get(module.split(".")[0])


def missing_optional(exc: ModuleNotFoundError) -> str | None:
    """The optional top-level module whose absence raised ``exc``, or None if it is not optional."""
    top = (exc.name or "").split(".")[0]
    return top if top in EXTRAS else None
