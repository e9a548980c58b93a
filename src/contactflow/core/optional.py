"""The optional dependency groups (pyproject extras) and the message for a missing one.

Heavy optional dependencies are imported at the top of the modules that cannot work without them
(``model/controlnet.py`` imports diffusers); `contactflow` imports only the module of the verb it
runs, and a missing group becomes ``MissingDependencyError`` naming the extra to install
(docs/architecture.md, "Optional dependencies").
"""

from __future__ import annotations

from contactflow.core.errors import ContactFlowError

EXTRAS = {
    "diffusers": "model", "transformers": "model", "accelerate": "model", "peft": "model", "ftfy": "model",
    "pybullet": "sim", "pybullet_data": "sim", "trimesh": "sim", "yourdfpy": "sim",
    "skimage": "metrics", "ray": "distributed", "rerun": "viz", "h5py": "readers",
}
"""Top-level import name -> the extra of ``pip install 'contactflow[EXTRA]'`` that provides it."""


class MissingDependencyError(ContactFlowError, ImportError):
    """An optional dependency is not installed.

    Args:
        module: the top-level module that could not be imported.
        needed_by: what needs it (a command, a function).
    """

    def __init__(self, module: str, needed_by: str):
        self.module = module
        extra = EXTRAS.get(module)
        hint = f"pip install 'contactflow[{extra}]'" if extra else f"pip install {module}"
        super().__init__(f"{needed_by} needs the optional dependency '{module}' ({hint})")


def missing_optional(exc: ModuleNotFoundError) -> str | None:
    """The optional top-level module whose absence raised ``exc``, or None if it is not optional."""
    top = (exc.name or "").split(".")[0]
    return top if top in EXTRAS else None
