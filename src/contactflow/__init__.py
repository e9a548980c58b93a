"""contactflow: embodiment-agnostic action conditioning of video world models via Contact Flow.

The functions a user calls, imported on first use (so ``import contactflow`` stays light)::

    import contactflow
    wm = contactflow.load_world_model("demo_contactflow")
    flow = contactflow.load_flow("episode.cflow.safetensors")
    video = wm.imagine(first_frame, flow, flow.camera)           # (T, H, W, 3) uint8
    result = contactflow.evaluate_clips({"a": video}, {"a": real}, {"a": agent_masks}, ["psnr", "ssim"])
"""

from importlib import import_module

__version__ = "0.1.0"

_LAZY = {
    "load_world_model": "contactflow.model.predictor",
    "WorldModel": "contactflow.model.predictor",
    "ImagineSettings": "contactflow.model.predictor",
    "ContactFlow": "contactflow.core.flow",
    "Camera": "contactflow.core.camera",
    "load_flow": "contactflow.core.io",
    "save_flow": "contactflow.core.io",
    "rasterize": "contactflow.core.raster",
    "evaluate_clips": "contactflow.metrics.evaluate",
    "LeRobotDataset": "contactflow.data.lerobot",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'contactflow' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
