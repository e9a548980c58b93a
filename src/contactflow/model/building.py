"""Building a world model's components for a preset (random weights, or shapes only under
``torch.device("meta")``) and checking loaded components against the preset."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.model import flow_matching as fm
from contactflow.model.block_pca_vae import KIND as BLOCK_PCA
from contactflow.model.block_pca_vae import BlockPCAVAE
from contactflow.model.configuration_contactflow import ModelPreset
from contactflow.model.controlnet import ContactFlowControlNet
from contactflow.model.vace import ContactFlowVACEAdapter


@dataclass
class ParameterCounts:
    """Parameter counts (numbers of scalars) of a world model's parts."""

    backbone: int
    branch: int
    vae: int
    text_encoder: int | None

    def to_dict(self) -> dict:
        return {"backbone": self.backbone, "branch": self.branch, "vae": self.vae, "text_encoder": self.text_encoder}


def count_parameters(module) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def build_transformer(preset: ModelPreset):
    """A randomly initialized backbone for ``preset`` (use under ``torch.device("meta")`` for counts)."""
    from diffusers import WanTransformer3DModel, WanVACETransformer3DModel

    cls = WanVACETransformer3DModel if preset.variant == "vace" else WanTransformer3DModel
    return cls(**preset.transformer)


def build_branch(preset: ModelPreset, transformer):
    """The contact-flow branch for ``transformer``: a ControlNet copy or a VACE adapter."""
    e = preset.encoder
    common = dict(spatial_factor=preset.vae_spatial, temporal_factor=preset.vae_temporal,
                  encoder_hidden_dim=e.hidden_dim, encoder_res_blocks=e.num_res_blocks,
                  position_center=tuple(e.position_center), depth_scale=e.depth_scale,
                  displacement_scale=e.displacement_scale)
    if preset.variant == "vace":
        return ContactFlowVACEAdapter(out_dim=preset.inner_dim, patch_size=preset.patch[1], **common)
    return ContactFlowControlNet.from_transformer(transformer, num_layers=preset.branch_layers,
                                                  stride=preset.branch_stride, **common)


def build_vae(preset: ModelPreset):
    if preset.vae.get("kind") == BLOCK_PCA:
        return BlockPCAVAE(**preset.vae)
    from diffusers import AutoencoderKLWan

    return AutoencoderKLWan(**preset.vae)


def load_vae(path: Path):
    """The VAE saved at ``path`` (``AutoencoderKLWan``, or the demo's :class:`BlockPCAVAE`), float32."""
    from diffusers import AutoencoderKLWan

    try:
        name = json.loads((Path(path) / "config.json").read_text()).get("_class_name")
    except (OSError, json.JSONDecodeError) as exc:
        raise FileFormatError(Path(path) / "config.json", f"unreadable VAE config ({exc})") from exc
    cls = BlockPCAVAE if name == BlockPCAVAE.__name__ else AutoencoderKLWan
    return cls.from_pretrained(path, torch_dtype=torch.float32)


def build_scheduler(preset: ModelPreset):
    from diffusers import FlowMatchEulerDiscreteScheduler

    return FlowMatchEulerDiscreteScheduler(num_train_timesteps=fm.NUM_TRAIN_TIMESTEPS, shift=preset.flow_shift)


def load_scheduler(folder, preset: ModelPreset):
    """The sampler a Wan folder ships (``scheduler/scheduler_config.json``), of the class it names.

    The Diffusers Wan repos ship ``UniPCMultistepScheduler`` with ``flow_shift`` and
    ``use_flow_sigmas``; loading that config into another class (e.g.
    ``FlowMatchEulerDiscreteScheduler``) silently drops the shift (timesteps 1000, 889, 778 ...
    instead of the shifted 999, 964, 923 ... at shift 3), which also moves a two-expert model's
    switch. Without a ``scheduler/`` folder: ``build_scheduler(preset)``.
    """
    import diffusers

    folder = Path(folder)
    path = folder / "scheduler_config.json"
    if not folder.is_dir():
        return build_scheduler(preset)
    try:
        name = json.loads(path.read_text()).get("_class_name", "FlowMatchEulerDiscreteScheduler")
    except (OSError, ValueError) as exc:
        raise FileFormatError(path, f"not a readable scheduler config: {exc}") from exc
    cls = getattr(diffusers, str(name), None)
    if cls is None or not hasattr(cls, "from_pretrained"):
        raise FileFormatError(path, f"unknown scheduler class {name!r} (diffusers {diffusers.__version__})")
    return cls.from_pretrained(folder)


def check_backbone(preset: ModelPreset, transformer, source) -> None:
    for key in ("in_channels", "num_layers", "num_attention_heads", "attention_head_dim"):
        want = preset.transformer.get(key)
        if want is not None and transformer.config[key] != want:
            raise ValidationError(f"transformer.{key}", f"{want} (preset {preset.name})",
                                  f"{transformer.config[key]}", source)


def check_branch(preset: ModelPreset, branch, transformer, source) -> None:
    inner = transformer.config.num_attention_heads * transformer.config.attention_head_dim
    width = branch.config.get("out_dim") or branch.config.num_attention_heads * branch.config.attention_head_dim
    if width != inner:
        raise ValidationError("branch width", f"{inner} (the backbone's)", f"{width}", source)
    if preset.variant == "controlnet":
        if branch.config.in_channels != transformer.config.in_channels:
            raise ValidationError("branch.in_channels", f"{transformer.config.in_channels}",
                                  f"{branch.config.in_channels}", source)
        if branch.config.backbone_layers != transformer.config.num_layers:
            raise ValidationError("branch.backbone_layers", f"{transformer.config.num_layers}",
                                  f"{branch.config.backbone_layers}", source)
