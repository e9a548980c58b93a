"""The model-input processor: the one place that turns raw inputs into model tensors and back.

Raw inputs are a first frame (or a dataset window) at its source resolution, a ContactFlow and the
camera it is seen through. The model sees clips of ``(num_frames, height, width)`` in [-1, 1] and a
(7, T, H, W) control video. In between, and nowhere else:

1. **geometry** (:class:`ResizePlan`): scale so the frame *covers* (width, height) keeping the
   aspect ratio, then center-crop; the camera gets the same resize and crop
   (``Camera.resized`` / ``Camera.cropped``) so the rasterized contact flow stays on its pixels;
2. **control** (:meth:`ContactFlowProcessor.control`): the contact flow rasterized at model
   resolution through that camera (``core.raster.rasterize``, ``splat_radius``), or the actor's
   silhouette for ``control_source="robot_silhouette"``;
3. **normalization**: uint8 ``x`` <-> ``x / 127.5 - 1`` (:meth:`to_model`, :meth:`to_uint8`).

The processor's settings (:class:`ProcessorConfig`) are saved with every checkpoint as
``processor_config.json`` (lerobot saves its pre/post-processors next to the weights the same
way), so training, ``imagine``, evaluation, the benchmark and the verify loop cut and scale
inputs identically.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from contactflow.core.atomic import atomic_write_bytes
from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.core.raster import rasterize
from contactflow.core.resize import ResizePlan
from contactflow.model.configuration_contactflow import check_clip_frames

PROCESSOR_CONFIG = "processor_config.json"
CONTROL_SOURCES = ("contact_flow", "robot_silhouette")
NORMALIZATIONS = ("uint8_to_unit",)  # x / 127.5 - 1: [0, 255] -> [-1, 1]
RESIZE_MODES = ("cover_center_crop",)


def frames_to_unit(frames: np.ndarray) -> torch.Tensor:
    """The one normalization: uint8 (..., H, W, 3) -> float32 ``x / 127.5 - 1`` in [-1, 1], same layout."""
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.shape[-1] != 3:
        raise ValidationError("frames", "uint8 (..., H, W, 3)", f"dtype {frames.dtype} shape {frames.shape}")
    frames = np.require(frames, requirements=("C", "W"))  # read-only frames (video readers) are copied
    return torch.from_numpy(frames).float().div_(127.5).sub_(1.0)


def unit_to_uint8(video: torch.Tensor) -> np.ndarray:
    """Its inverse for model outputs: (B, 3, T, H, W) in [-1, 1] -> (B, T, H, W, 3) uint8 (rounded, clamped)."""
    if video.ndim != 5 or video.shape[1] != 3:
        raise ValidationError("video", "(B, 3, T, H, W)", f"shape {tuple(video.shape)}")
    v = ((video.float() + 1.0) * 127.5).round().clamp(0, 255).to(torch.uint8)
    return v.permute(0, 2, 3, 4, 1).cpu().numpy()


def silhouette_control(agent_mask: np.ndarray) -> np.ndarray:
    """(T, H, W) bool actor mask -> (T, 7, H, W) float32 control video: the mask in ``w``."""
    control = np.zeros((agent_mask.shape[0], 7, *agent_mask.shape[1:]), np.float32)
    control[:, 6] = agent_mask
    return control


class OutOfDistributionWarning(UserWarning):
    """The inputs differ from what the model was trained on (resolution, camera, embodiment)."""


@dataclass(frozen=True)
class ProcessorConfig:
    """How raw inputs become model tensors; saved as ``processor_config.json`` with a checkpoint.

    Attributes:
        height: model frame height, pixels (the preset's clip size).
        width: model frame width, pixels.
        num_frames: frames per clip, 4k + 1.
        frame_stride: every n-th source frame makes one model frame (training's ``frame_stride``).
        fps: frame rate of the model's clips (source fps / frame_stride at training).
        splat_radius: raster splat radius of the contact flow, pixels.
        control_source: ``"contact_flow"`` (the paper's signal) or ``"robot_silhouette"`` (baseline).
        normalization: pixel normalization; ``"uint8_to_unit"`` = ``x / 127.5 - 1``.
        resize: ``"cover_center_crop"``: scale to cover (width, height) keeping aspect, center-crop.
        train_source_size: (width, height) of the training frames before the resize, when known.
        train_embodiments: embodiments seen in training, when known (for the out-of-distribution warning).
    """

    height: int
    width: int
    num_frames: int
    frame_stride: int = 1
    fps: float = 8.0
    splat_radius: int = 0
    control_source: str = "contact_flow"
    normalization: str = "uint8_to_unit"
    resize: str = "cover_center_crop"
    train_source_size: tuple[int, int] | None = None
    train_embodiments: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self):
        for name in ("height", "width", "num_frames", "frame_stride"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValidationError(f"processor.{name}", "a positive integer", repr(v))
        check_clip_frames(self.num_frames, field="processor.num_frames")
        if int(self.splat_radius) != self.splat_radius or self.splat_radius < 0:
            raise ValidationError("processor.splat_radius", "a non-negative integer", repr(self.splat_radius))
        if not self.fps > 0:
            raise ValidationError("processor.fps", "a positive frame rate", repr(self.fps))
        for name, allowed in (("control_source", CONTROL_SOURCES), ("normalization", NORMALIZATIONS),
                              ("resize", RESIZE_MODES)):
            if getattr(self, name) not in allowed:
                raise ValidationError(f"processor.{name}", f"one of {allowed}", repr(getattr(self, name)))
        if self.train_source_size is not None:
            object.__setattr__(self, "train_source_size", tuple(int(v) for v in self.train_source_size))
        object.__setattr__(self, "train_embodiments", tuple(sorted(set(self.train_embodiments))))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["train_source_size"] = list(self.train_source_size) if self.train_source_size else None
        d["train_embodiments"] = list(self.train_embodiments)
        return d

    @classmethod
    def from_dict(cls, d: dict, source=None) -> ProcessorConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValidationError("processor", f"fields of {sorted(names)}", f"unknown {unknown}", source)
        return cls(**d)


@dataclass
class ModelInputs:
    """What :meth:`ContactFlowProcessor.prepare` returns.

    Attributes:
        first_frame: (H, W, 3) uint8 at model resolution (what the model sees).
        control: (K, T, 7, H, W) float32 control videos, one per flow.
        camera: the camera of the model frame (resized and cropped).
        plan: the resize/crop that was applied.
    """

    first_frame: np.ndarray
    control: np.ndarray
    camera: Camera
    plan: ResizePlan


class ContactFlowProcessor:
    """Turns (first frame, ContactFlow, Camera) or a dataset window into model inputs, and outputs into frames.

    Args:
        config: the settings (clip size, stride, fps, splat radius, control source, normalization).
    """

    def __init__(self, config: ProcessorConfig):
        self.config = config

    def __repr__(self) -> str:
        return f"ContactFlowProcessor({self.config})"

    # ------------------------------------------------------------------ construction and files
    @classmethod
    def from_preset(cls, preset, **overrides) -> ContactFlowProcessor:
        """Defaults from a ``ModelPreset`` (its clip size and fps), with field overrides."""
        base = {"height": preset.height, "width": preset.width, "num_frames": preset.num_frames, "fps": preset.fps}
        return cls(ProcessorConfig(**{**base, **overrides}))

    def save_pretrained(self, directory: str | Path) -> Path:
        path = Path(directory) / PROCESSOR_CONFIG
        atomic_write_bytes(path, (json.dumps(self.config.to_dict(), indent=2) + "\n").encode())
        return path

    @classmethod
    def from_pretrained(cls, directory: str | Path, preset=None) -> ContactFlowProcessor:
        """The processor saved with a checkpoint.

        Checkpoints written before the processor existed have none; for them the settings come
        from their ``train_config.json`` (the training data's clip size, stride, splat radius and
        control source) and the preset's fps, and a warning says so.
        """
        directory = Path(directory)
        path = directory / PROCESSOR_CONFIG
        if path.is_file():
            try:
                return cls(ProcessorConfig.from_dict(json.loads(path.read_text()), path))
            except json.JSONDecodeError as exc:
                raise FileFormatError(path, f"not JSON: {exc}") from exc
        if preset is None:
            raise FileFormatError(path, "no processor config and no preset to derive one from")
        overrides = {}
        train = directory / "train_config.json"
        if train.is_file():
            data = json.loads(train.read_text()).get("data", {})
            overrides = {k: data[k] for k in ("height", "width", "num_frames", "frame_stride", "splat_radius",
                                               "control_source") if k in data}
        warnings.warn(f"{directory}: no {PROCESSOR_CONFIG}; using "
                      f"{'train_config.json' if overrides else 'the preset'} settings", stacklevel=2)
        return cls.from_preset(preset, **overrides)

    # ------------------------------------------------------------------ geometry
    def plan(self, src_width: int, src_height: int) -> ResizePlan:
        return ResizePlan.cover(src_width, src_height, self.config.width, self.config.height)

    def out_of_distribution(self, src_width: int, src_height: int, camera: Camera | None = None,
                            embodiment: str | None = None) -> list[str]:
        """Reasons the inputs differ from the training inputs (empty when they match or nothing is known)."""
        c = self.config
        reasons = []
        if c.train_source_size is not None and (src_width, src_height) != tuple(c.train_source_size):
            tw, th = c.train_source_size
            reasons.append(f"source frames are {src_width}x{src_height}, training frames were {tw}x{th} "
                           f"(resized and cropped to {c.width}x{c.height} either way)")
        elif src_width < c.width or src_height < c.height:
            reasons.append(f"source frames ({src_width}x{src_height}) are smaller than the model's "
                           f"{c.width}x{c.height}: they are upscaled")
        if abs(src_width / src_height - c.width / c.height) > 0.02 and c.train_source_size is None:
            reasons.append(f"aspect ratio {src_width / src_height:.2f} differs from the model's "
                           f"{c.width / c.height:.2f}: the center crop drops part of the frame")
        if camera is not None and camera.width and (camera.width, camera.height) != (src_width, src_height) and \
                abs(camera.width / camera.height - src_width / src_height) > 0.02:
            reasons.append(f"the camera is for a {camera.width}x{camera.height} image, the frame is "
                           f"{src_width}x{src_height} (different aspect): the contact flow will not line up")
        if embodiment and c.train_embodiments and embodiment not in c.train_embodiments:
            reasons.append(f"embodiment '{embodiment}' was not in training ({', '.join(c.train_embodiments)})")
        return reasons

    # ------------------------------------------------------------------ control
    def control(self, flow: ContactFlow | None, camera: Camera, agent_mask: np.ndarray | None = None) -> np.ndarray:
        """(T, 7, H, W) float32 control video at model resolution.

        Args:
            flow: the clip's contact flow (``contact_flow`` source), already cut to the clip.
            camera: the model-frame camera (from :meth:`ResizePlan.camera`).
            agent_mask: (T, H, W) bool at model resolution (``robot_silhouette`` source).
        """
        c = self.config
        if c.control_source == "robot_silhouette":
            if agent_mask is None:
                raise ValidationError("agent_mask", "the actor's mask (the model's control is its silhouette)",
                                      "None")
            return silhouette_control(agent_mask)
        if flow is None:
            raise ValidationError("flow", "a ContactFlow", "None")
        return np.asarray(rasterize(flow, c.height, c.width, camera=camera, splat_radius=c.splat_radius).video,
                          np.float32)

    # ------------------------------------------------------------------ inference inputs
    def prepare(self, first_frame: np.ndarray, flows: list[ContactFlow], camera: Camera | None = None,
                embodiment: str | None = None, warn: bool = True,
                agent_masks: list[np.ndarray] | None = None) -> ModelInputs:
        """Model inputs for one scene and K candidate flows.

        Args:
            first_frame: (H_src, W_src, 3) uint8 at its source resolution.
            flows: K ContactFlows of ``num_frames`` frames each (already cut and resampled).
            camera: the camera the flows are seen through (None: each flow's own camera).
            embodiment: the actor, for the out-of-distribution warning.
            warn: emit :class:`OutOfDistributionWarning` for inputs unlike the training inputs.
            agent_masks: for a ``robot_silhouette`` model, K (T, H_src, W_src) bool actor masks
                (e.g. the planned silhouette, ``sim.runner.planned_agent_masks``), one per flow.
        """
        first = np.asarray(first_frame)
        if first.ndim != 3 or first.shape[2] != 3 or first.dtype != np.uint8:
            raise ValidationError("first_frame", "an (H, W, 3) uint8 image", f"shape {first.shape} dtype {first.dtype}")
        if not flows:
            raise ValidationError("flows", "at least one ContactFlow", "none")
        for i, f in enumerate(flows):
            if not isinstance(f, ContactFlow):
                raise ValidationError(f"flows[{i}]", "a ContactFlow", type(f).__name__)
            if f.num_frames != self.config.num_frames:
                raise ValidationError(f"flows[{i}].num_frames", f"{self.config.num_frames} (the model's clip length; "
                                      "cut it with ContactFlow.crop)", str(f.num_frames))
        cam = camera if camera is not None else flows[0].camera
        if cam is None:
            raise ValidationError("camera", "a Camera (the flow has none)", "None")
        src_h, src_w = first.shape[:2]
        if warn:
            for reason in self.out_of_distribution(src_w, src_h, cam, embodiment):
                warnings.warn(reason, OutOfDistributionWarning, stacklevel=3)
        plan = self.plan(src_w, src_h)
        model_cam = plan.camera(cam)
        if self.config.control_source == "robot_silhouette":
            if agent_masks is None or len(agent_masks) != len(flows):
                raise ValidationError("agent_masks", f"{len(flows)} actor masks (the model's control is the "
                                      "robot silhouette)", "none" if agent_masks is None else str(len(agent_masks)))
            masks = [np.stack([plan.mask(m) for m in np.asarray(a, bool)]) for a in agent_masks]
            control = np.stack([self.control(f, model_cam, m) for f, m in zip(flows, masks)])
        else:
            control = np.stack([self.control(f, model_cam) for f in flows])
        return ModelInputs(plan.rgb(first), control, model_cam, plan)

    # ------------------------------------------------------------------ training windows
    def window(self, rgb: np.ndarray, camera: Camera, flow: ContactFlow | None,
               agent_mask: np.ndarray | None = None) -> dict:
        """A dataset window at model resolution.

        Args:
            rgb: (T, H_src, W_src, 3) uint8 source frames (already strided).
            camera: the source camera.
            flow: the window's contact flow (cut and resampled to the T frames).
            agent_mask: (T, H_src, W_src) bool actor mask, or None (no segmentation: all False).

        Returns:
            ``rgb`` (T, H, W, 3) uint8, ``agent_mask`` (T, H, W) bool, ``control`` (T, 7, H, W)
            float32, ``camera`` (the model-frame camera), ``plan``.
        """
        rgb = np.asarray(rgb)
        T, src_h, src_w = rgb.shape[:3]
        plan = self.plan(src_w, src_h)
        model_cam = plan.camera(camera)
        frames = np.stack([plan.rgb(f) for f in rgb])
        if agent_mask is not None:
            agent = np.stack([plan.mask(m) for m in agent_mask])
        else:
            agent = np.zeros((T, self.config.height, self.config.width), bool)
        control = self.control(flow, model_cam, agent)
        return {"rgb": frames, "agent_mask": agent, "control": control, "camera": model_cam, "plan": plan}

    # ------------------------------------------------------------------ normalization
    def to_model(self, frames: np.ndarray) -> torch.Tensor:
        """(..., H, W, 3) uint8 -> (..., 3, H, W)-ordered float32 in [-1, 1] as the model expects:
        (T, H, W, 3) -> (3, T, H, W); (H, W, 3) -> (1, 3, 1, H, W) (a first frame)."""
        x = frames_to_unit(frames)
        if x.ndim == 3:
            return x.permute(2, 0, 1)[None, :, None].contiguous()
        if x.ndim == 4:
            return x.permute(3, 0, 1, 2).contiguous()
        raise ValidationError("frames", "(H, W, 3) or (T, H, W, 3)", f"shape {tuple(x.shape)}")

    @staticmethod
    def to_uint8(video: torch.Tensor) -> np.ndarray:
        """(B, 3, T, H, W) in [-1, 1] -> (B, T, H, W, 3) uint8 (rounded, clamped)."""
        return unit_to_uint8(video)
