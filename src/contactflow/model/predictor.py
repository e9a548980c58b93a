"""The predictor API: load a world model by name and imagine clips from raw inputs.

::

    import contactflow
    wm = contactflow.load_world_model("demo_contactflow")        # or a folder, or owner/name
    video = wm.imagine(first_frame, flow, camera)                  # (T, H, W, 3) uint8
    videos = wm.imagine_batch(first_frame, [flow_a, flow_b], camera)  # (K, T, H, W, 3) uint8

The inputs are raw: the first frame at its source resolution and the camera it was taken with;
the model's processor (saved with the checkpoint) resizes and crops both exactly as training did.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.model.configuration_contactflow import ModelPreset
from contactflow.model.model_names import DEMO_MODELS_DIR, resolve_model
from contactflow.model.processor_contactflow import ContactFlowProcessor, ModelInputs
from contactflow.model.world_model import ContactFlowWorldModel


@dataclass
class ImagineSettings:
    """Sampling settings of :meth:`WorldModel.imagine`.

    Attributes:
        steps: sampler steps (None: the model's own, ``ContactFlowWorldModel.default_steps``).
        guidance: classifier-free guidance on the control (1 = none, one pass per step).
        seed: noise seed (same seed, same clip).
        prompt: text prompt ("" when None).
        decode: how latents become frames (``DECODE_MODES``; see ``ContactFlowWorldModel.imagine``).
        control_scale: scale of the contact-flow branch (0 = unconditioned).
    """

    steps: int | None = None
    guidance: float = 1.0
    seed: int = 0
    prompt: str | None = None
    decode: str = "direct"
    control_scale: float = 1.0


class WorldModel:
    """A contact-flow world model with its processor.

    Args:
        model: the network (backbone, branch, VAE, text encoder, scheduler).
        processor: the input processor it was trained with.
        name: the name or folder it was loaded from.
    """

    def __init__(self, model: ContactFlowWorldModel, processor: ContactFlowProcessor, name: str = ""):
        self.model = model
        self.processor = processor
        self.name = name

    def __repr__(self) -> str:
        c = self.processor.config
        return (f"WorldModel({self.name!r}, preset={self.preset.name}, {c.num_frames}x{c.height}x{c.width} "
                f"at {c.fps:g} fps, control={c.control_source})")

    @property
    def preset(self) -> ModelPreset:
        return self.model.preset

    @property
    def num_frames(self) -> int:
        """Frames per imagined clip (the first is the given frame)."""
        return self.processor.config.num_frames

    def prepare(self, first_frame: np.ndarray, flows: list[ContactFlow], camera: Camera | None = None,
                embodiment: str | None = None) -> ModelInputs:
        """The model-resolution first frame, control videos and camera (see ``ContactFlowProcessor.prepare``)."""
        return self.processor.prepare(first_frame, flows, camera, embodiment)

    def imagine(self, first_frame: np.ndarray, flow: ContactFlow, camera: Camera | None = None,
                settings: ImagineSettings | None = None, embodiment: str | None = None,
                reference_frame: np.ndarray | None = None) -> np.ndarray:
        """Imagine the clip that follows ``first_frame`` when the contacts move as ``flow`` says.

        Args:
            first_frame: (H, W, 3) uint8, any resolution (resized and center-cropped to the model's).
            flow: a ContactFlow of :attr:`num_frames` frames at the model's fps.
            camera: the camera of ``first_frame`` (None: the flow's own camera).
            settings: sampling settings (defaults: 30 steps, no guidance, seed 0, direct decoding).
            embodiment: the actor's name, checked against the training embodiments (a warning).
            reference_frame: for a model trained with a reference frame (``preset.reference_frame``):
                the same camera's view before the actor reached the object, shaped as
                ``first_frame`` (None: the first frame itself); other models ignore it.

        Returns:
            (T, h, w, 3) uint8 at model resolution (``processor.config`` height x width); frame 0
            is the model's rendering of the first frame.
        """
        return self.imagine_batch(first_frame, [flow], camera, settings, embodiment, reference_frame)[0]

    def imagine_batch(self, first_frame: np.ndarray, flows: list[ContactFlow], camera: Camera | None = None,
                      settings: ImagineSettings | None = None, embodiment: str | None = None,
                      reference_frame: np.ndarray | None = None) -> np.ndarray:
        """Imagine one clip per candidate flow from one first frame (one sampling batch).

        Args:
            first_frame: (H, W, 3) uint8.
            flows: K ContactFlows of :attr:`num_frames` frames each.
            camera, settings, embodiment, reference_frame: as in :meth:`imagine`.

        Returns:
            (K, T, h, w, 3) uint8.
        """
        s = settings or ImagineSettings()
        inputs = self.prepare(first_frame, list(flows), camera, embodiment)
        reference = None
        if reference_frame is not None:
            if np.shape(reference_frame) != np.shape(first_frame):
                raise ValidationError("reference_frame", f"an image shaped as the first frame {np.shape(first_frame)}",
                                      f"shape {np.shape(reference_frame)}")
            reference = inputs.plan.rgb(np.asarray(reference_frame))
        return self.model.imagine(inputs.first_frame, inputs.control, prompt=s.prompt, steps=s.steps,
                                  guidance=s.guidance, seed=s.seed, control_scale=s.control_scale, decode=s.decode,
                                  reference_frame=reference)


def load_world_model(name_or_path: str | Path, device: str | torch.device = "cpu",
                     dtype: torch.dtype = torch.float32, preset: str | ModelPreset | None = None,
                     base: str | Path | None = None, models_dir: str | Path = DEMO_MODELS_DIR) -> WorldModel:
    """Load a world model and its processor by name.

    Args:
        name_or_path: a checkpoint folder, a committed demo model name (``demo_contactflow``, ...,
            whatever ``contactflow/assets/models/`` holds), a preset name (``tiny``: random
            weights), or a Hugging Face id resolved from the local cache only.
        device: torch device.
        dtype: weights dtype of the transformer / branch / text encoder (the VAE stays float32).
        preset: the preset of a plain Wan diffusers folder.
        base: the Wan folder of a branch-only checkpoint.
        models_dir: where demo models are listed.

    Raises:
        ValidationError: an unknown name (the message lists what is accepted).
        MissingWeightsError: a Hugging Face id that is not in the local cache (with the download command).
    """
    resolved = resolve_model(name_or_path, preset, models_dir)
    if resolved.path is None:
        model = ContactFlowWorldModel.from_preset(resolved.preset, device=device)
        return WorldModel(model, ContactFlowProcessor.from_preset(model.preset), resolved.name)
    model = ContactFlowWorldModel.from_pretrained(resolved.path, preset=resolved.preset, base=base, device=device,
                                                  dtype=dtype)
    if (resolved.path / "processor_config.json").is_file() or (resolved.path / "train_config.json").is_file():
        processor = ContactFlowProcessor.from_pretrained(resolved.path, model.preset)
    else:
        processor = ContactFlowProcessor.from_preset(model.preset)
    return WorldModel(model, processor, resolved.name)
