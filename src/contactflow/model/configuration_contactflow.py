"""Model presets: named, documented configurations of a Contact-Flow-conditioned Wan world model.

A preset fixes everything that changes the shape of a checkpoint: the Wan backbone config (one or
two experts), the VAE, the text encoder, the conditioning scheme for the clean first frame, the
control branch (ControlNet or VACE adapter) and the ContactFlowEncoder normalization. Presets are
named instances (``ModelPreset.tiny``, ``ModelPreset.wan22_ti2v_5b`` ...); ``get_preset(name)``
looks one up by name.

Conditioning schemes for the clean first-frame latent ``z0`` (never noised, never in the loss):

- ``"ti2v"`` (Wan2.2-TI2V-5B, ``expand_timesteps``): latent frame 0 of the transformer input is
  replaced by ``z0`` and its tokens get the per-token timestep 0.
- ``"i2v"`` (Wan2.1/2.2 I2V): the input is ``cat([x_s, mask(4), z_cond])`` along channels, where
  ``z_cond`` encodes the first frame followed by zeros and ``mask`` marks latent frame 0 as known.
- ``"vace"`` (Wan2.1-VACE): ``z0`` enters the VACE context as the kept frame (context mask 0 on
  frame 0, 1 elsewhere); the generated latent frame 0 is excluded from the loss and replaced by
  ``z0`` after sampling.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from contactflow.core.errors import ValidationError

# how sampled latents become frames (ContactFlowWorldModel.render / imagine)
DECODE_MODES = ("direct", "first_frame_residual", "first_frame_composite")

VARIANTS = ("controlnet", "vace")
CONDITIONINGS = ("ti2v", "i2v", "vace")
PREDICTIONS = ("velocity", "sample")


@dataclass(frozen=True)
class EncoderSettings:
    """Normalization and size of the :class:`~contactflow.model.encoder.ContactFlowEncoder`.

    Attributes:
        hidden_dim: channels of the conv/residual stack.
        num_res_blocks: residual blocks (3x3x3 convs) after the unshuffle projection.
        position_center: (x, y, z) meters subtracted from contact positions (camera frame) before
            scaling; the default puts a tabletop workspace around zero.
        depth_scale: meters; centered positions are divided by it (a ~1 m workspace -> ~[-1, 1]).
        displacement_scale: per-frame displacements (meters) are multiplied by it (1 cm/frame
            -> 0.5 at the default 50).
    """

    hidden_dim: int = 64
    num_res_blocks: int = 2
    position_center: tuple[float, float, float] = (0.0, 0.0, 1.0)
    depth_scale: float = 1.0
    displacement_scale: float = 50.0


@dataclass(frozen=True)
class ModelPreset:
    """A named world-model configuration.

    Attributes:
        name: preset name (``tiny``, ``wan22_ti2v_5b``, ...), stored in every checkpoint.
        hf_repo: the Hugging Face repo of the Wan weights (diffusers layout), or None (built in code).
        variant: ``"controlnet"`` (trainable copy of the first blocks) or ``"vace"`` (adapter into
            the VACE context of a stock VACE checkpoint).
        conditioning: how the clean first-frame latent enters: ``"ti2v"``, ``"i2v"`` or ``"vace"``.
        transformer: kwargs of ``WanTransformer3DModel`` (``WanVACETransformer3DModel`` for vace).
        vae: kwargs of ``AutoencoderKLWan`` (with ``kind="block_pca"``: of the demo's linear
            ``BlockPCAVAE``, ``model/block_pca_vae.py``).
        text_encoder: kwargs of a ``UMT5Config`` for a tiny text encoder built in code, or None to
            load ``text_encoder/`` + ``tokenizer/`` from the checkpoint directory.
        two_experts: Wan2.2-A14B style high-noise ``transformer`` and low-noise ``transformer_2``.
        boundary_ratio: expert switch: timesteps ``>= boundary_ratio * 1000`` use the high-noise
            expert. Each expert gets its own control branch (copied from that expert).
        branch_layers: ControlNet: number of copied blocks N.
        branch_stride: ControlNet: the residual j is added after backbone block ``i = j * stride``
            (blocks with ``i % stride == 0``), TheDenk's scheme.
        encoder: ContactFlowEncoder normalization/size.
        num_frames: default clip length (4k + 1).
        height: default height in pixels (multiple of VAE spatial factor x patch size).
        width: default width in pixels.
        fps: frames per second of training clips.
        max_text_len: text tokens (Wan uses 512).
        flow_shift: timestep shift of the sampler built when a Wan folder ships no ``scheduler/``
            (Wan's rule: 5.0 at 720p, 3.0 at 480p; the presets run 480x832, so 3.0). A folder's
            ``scheduler/`` is loaded as the class it names, with its own ``flow_shift``
            (``building.load_scheduler``).
        prediction: what the network's output means: ``"velocity"`` (Wan's ``v = eps - z``, every
            released Wan checkpoint) or ``"sample"`` (the clean latents ``z``; the velocity the
            sampler and the loss use is ``(x_s - z_hat) / max(s, 0.05)``,
            ``flow_matching.velocity_from_sample``). A network whose tokens are as wide as its
            hidden size cannot pass the noise through and so leaks it into the clean estimate as
            speckle; predicting the sample does not need to (Li & He 2025, "Back to Basics: Let
            Denoising Generative Models Denoise"). For models trained from scratch.
        reference_frame: ti2v + controlnet only: the clean latent of a reference frame (the scene
            before the actor reached the object; the first frame when none is given) is appended
            after the clip's latent frames as one more clean frame (timestep 0, its output
            dropped), so the model can take the object's appearance from it where the actor hides
            the object in the first frame (as Wan2.1 VACE takes reference images). The control
            branch does not see it. No weights change: a checkpoint trained without it loads.
        residual_latents: the model generates ``z_t - z_0`` (latent frame t minus the first
            frame's latent) instead of ``z_t``, so a static background is exactly 0. Exact for
            the demo's block codec (a static cell codes identically in every latent frame); with a
            causal Wan VAE frame 0 codes differently, so it is only a change of origin there.
    """

    name: str
    hf_repo: str | None
    variant: str
    conditioning: str
    transformer: dict
    vae: dict
    text_encoder: dict | None = None
    two_experts: bool = False
    boundary_ratio: float | None = None
    branch_layers: int = 2
    branch_stride: int = 1
    encoder: EncoderSettings = field(default_factory=EncoderSettings)
    num_frames: int = 17
    height: int = 64
    width: int = 64
    fps: float = 8.0
    max_text_len: int = 16
    flow_shift: float = 3.0
    prediction: str = "velocity"
    residual_latents: bool = False
    reference_frame: bool = False

    # named instances, filled below
    tiny: ClassVar[ModelPreset]
    tiny_pca: ClassVar[ModelPreset]
    tiny_pca_sample: ClassVar[ModelPreset]
    tiny_pca_sample_residual: ClassVar[ModelPreset]
    tiny_i2v: ClassVar[ModelPreset]
    tiny_vace: ClassVar[ModelPreset]
    wan22_ti2v_5b: ClassVar[ModelPreset]
    wan22_i2v_a14b: ClassVar[ModelPreset]
    wan21_vace_14b: ClassVar[ModelPreset]

    def __post_init__(self):
        # plain JSON values (lists, not tuples) so that a preset equals itself after a save/load
        for name in ("transformer", "vae", "text_encoder"):
            object.__setattr__(self, name, json.loads(json.dumps(getattr(self, name))))
        object.__setattr__(self, "encoder", dataclasses.replace(
            self.encoder, position_center=tuple(float(v) for v in self.encoder.position_center)))
        if self.variant not in VARIANTS:
            raise ValidationError("preset.variant", f"one of {VARIANTS}", repr(self.variant))
        if self.conditioning not in CONDITIONINGS:
            raise ValidationError("preset.conditioning", f"one of {CONDITIONINGS}", repr(self.conditioning))
        if (self.variant == "vace") != (self.conditioning == "vace"):
            raise ValidationError("preset.conditioning", "'vace' exactly when variant is 'vace'",
                                  f"variant={self.variant!r}, conditioning={self.conditioning!r}")
        if self.prediction not in PREDICTIONS:
            raise ValidationError("preset.prediction", " or ".join(repr(p) for p in PREDICTIONS), repr(self.prediction))
        if self.reference_frame and (self.conditioning, self.variant) != ("ti2v", "controlnet"):
            raise ValidationError("preset.reference_frame", "a ti2v controlnet preset",
                                  f"conditioning={self.conditioning!r}, variant={self.variant!r}")
        if self.two_experts and self.boundary_ratio is None:
            raise ValidationError("preset.boundary_ratio", "a ratio in (0, 1) for two experts", "None")
        n = self.transformer.get("num_layers", 40)
        if self.variant == "controlnet" and not 1 <= self.branch_layers <= n:
            raise ValidationError("preset.branch_layers", f"1..{n}", repr(self.branch_layers))
        if self.variant == "controlnet" and (self.branch_layers - 1) * self.branch_stride >= n:
            raise ValidationError("preset.branch_stride", f"(branch_layers - 1) * stride < {n} backbone blocks",
                                  f"{self.branch_layers} layers x stride {self.branch_stride}")
        check_clip_size(self, self.num_frames, self.height, self.width, field_prefix="preset")

    # ------------------------------------------------------------------ derived sizes
    @property
    def vae_temporal(self) -> int:
        """VAE temporal compression (4 for every Wan VAE)."""
        return int(self.vae.get("scale_factor_temporal", 4))

    @property
    def vae_spatial(self) -> int:
        """VAE spatial compression (8 for Wan2.1, 16 for the Wan2.2 5B VAE)."""
        return int(self.vae.get("scale_factor_spatial", 8))

    @property
    def patch(self) -> tuple[int, int, int]:
        return tuple(self.transformer.get("patch_size", (1, 2, 2)))

    @property
    def z_dim(self) -> int:
        return int(self.vae.get("z_dim", 16))

    @property
    def inner_dim(self) -> int:
        t = self.transformer
        return int(t.get("num_attention_heads", 40)) * int(t.get("attention_head_dim", 128))

    @property
    def pixel_per_token(self) -> int:
        """Pixels per token side: VAE spatial factor x patch size."""
        return self.vae_spatial * self.patch[1]

    def latent_shape(self, num_frames: int, height: int, width: int) -> tuple[int, int, int, int]:
        """(C, T', H', W') of the VAE latent of a (num_frames, height, width) clip."""
        return (self.z_dim, (num_frames - 1) // self.vae_temporal + 1, height // self.vae_spatial,
                width // self.vae_spatial)

    def replace(self, **changes) -> ModelPreset:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelPreset:
        d = dict(d)
        d["encoder"] = EncoderSettings(**{k: tuple(v) if isinstance(v, list) else v
                                          for k, v in d.get("encoder", {}).items()})
        return cls(**d)

    def default_weights_dir(self) -> Path:
        """Where real weights are looked for when no path is given: ``$CONTACTFLOW_MODELS/<repo>``."""
        root = Path(os.environ.get("CONTACTFLOW_MODELS", Path.home() / ".cache" / "contactflow" / "models"))
        return root / (self.hf_repo or self.name).replace("/", "--")


def check_clip_frames(num_frames, temporal_factor: int = 4, field: str = "clip.num_frames", source=None) -> None:
    """Raise ValidationError unless ``num_frames`` is ``t k + 1`` (the Wan VAE keeps frame 0 and
    compresses each following group of ``t = temporal_factor`` frames into one latent frame).

    The one check of the clip-length rule (presets, training data, loss weights)."""
    t = temporal_factor
    if int(num_frames) != num_frames or num_frames < 1 or (num_frames - 1) % t != 0:
        raise ValidationError(field, f"{t}k + 1 frames (1, {t + 1}, {2 * t + 1}, ...)", repr(num_frames), source)


def check_clip_size(preset: ModelPreset, num_frames: int, height: int, width: int, field_prefix: str = "clip",
                    source=None) -> None:
    """Raise ValidationError unless (num_frames, height, width) fit the VAE and the patch grid."""
    check_clip_frames(num_frames, preset.vae_temporal, f"{field_prefix}.num_frames", source)
    m = preset.pixel_per_token
    for name, v in (("height", height), ("width", width)):
        if int(v) != v or v <= 0 or v % m != 0:
            raise ValidationError(f"{field_prefix}.{name}",
                                  f"a positive multiple of {m} (VAE factor {preset.vae_spatial} x patch "
                                  f"{preset.patch[1]})", repr(v), source)


# ---------------------------------------------------------------------- the presets
_TINY_TRANSFORMER = dict(
    patch_size=(1, 2, 2), num_attention_heads=4, attention_head_dim=32, in_channels=16, out_channels=16,
    text_dim=32, freq_dim=64, ffn_dim=256, num_layers=4, cross_attn_norm=True, qk_norm="rms_norm_across_heads",
    rope_max_seq_len=64,
)
# 64x64 RGB -> 16x16 latent (spatial 4), 4k+1 frames -> k+1 latent frames
_TINY_VAE = dict(base_dim=16, z_dim=16, dim_mult=[1, 2, 2], num_res_blocks=1, temperal_downsample=[True, True],
                 scale_factor_spatial=4, scale_factor_temporal=4, latents_mean=[0.0] * 16, latents_std=[1.0] * 16)
_TINY_TEXT = dict(vocab_size=384, d_model=32, d_kv=8, d_ff=64, num_layers=1, num_heads=4,
                  relative_attention_num_buckets=8, relative_attention_max_distance=16, dropout_rate=0.0)

ModelPreset.tiny = ModelPreset(
    name="tiny", hf_repo=None, variant="controlnet", conditioning="ti2v", transformer=_TINY_TRANSFORMER,
    vae=_TINY_VAE, text_encoder=_TINY_TEXT, branch_layers=2, branch_stride=2,
    encoder=EncoderSettings(hidden_dim=64, num_res_blocks=1, position_center=(0.0, 0.0, 1.0), depth_scale=0.5,
                            displacement_scale=50.0),
    num_frames=17, height=64, width=64, fps=8.0, max_text_len=16, flow_shift=1.0,
)
# the demo's linear codec (model/block_pca_vae.py): same latent grid, 32 principal components per block
ModelPreset.tiny_pca = ModelPreset.tiny.replace(
    name="tiny_pca", transformer=dict(_TINY_TRANSFORMER, in_channels=32, out_channels=32),
    vae=dict(kind="block_pca", scale_factor_spatial=4, scale_factor_temporal=4, in_channels=3, z_dim=32,
             latents_mean=[0.0] * 32, latents_std=[1.0] * 32),
)
# the same network generating clean latents relative to the first frame's (demo models v3, docs/model.md)
ModelPreset.tiny_pca_sample = ModelPreset.tiny_pca.replace(name="tiny_pca_sample", prediction="sample")
ModelPreset.tiny_pca_sample_residual = ModelPreset.tiny_pca.replace(
    name="tiny_pca_sample_residual", prediction="sample", residual_latents=True)
ModelPreset.tiny_i2v = ModelPreset.tiny.replace(
    name="tiny_i2v", conditioning="i2v", transformer=dict(_TINY_TRANSFORMER, in_channels=36),
    two_experts=True, boundary_ratio=0.9,
)
ModelPreset.tiny_vace = ModelPreset.tiny.replace(
    name="tiny_vace", variant="vace", conditioning="vace",
    transformer=dict(_TINY_TRANSFORMER, vace_layers=[0, 2], vace_in_channels=2 * 16 + 4 * 4),
)

_WAN_14B = dict(patch_size=(1, 2, 2), num_attention_heads=40, attention_head_dim=128, in_channels=16, out_channels=16,
                text_dim=4096, freq_dim=256, ffn_dim=13824, num_layers=40, cross_attn_norm=True,
                qk_norm="rms_norm_across_heads", eps=1e-6, rope_max_seq_len=1024)
# latents_mean / latents_std of the released VAEs' config.json (Wan-AI/Wan2.1-*-Diffusers/vae, the 16-channel
# Wan2.1 VAE; Wan-AI/Wan2.2-TI2V-5B-Diffusers/vae, the 48-channel Wan2.2 VAE)
_WAN21_LATENTS_MEAN = [-0.7571, -0.7089, -0.9113, 0.1075, -0.1745, 0.9653, -0.1517, 1.5508,
                       0.4134, -0.0715, 0.5517, -0.3632, -0.1922, -0.9497, 0.2503, -0.2921]
_WAN21_LATENTS_STD = [2.8184, 1.4541, 2.3275, 2.6558, 1.2196, 1.7708, 2.6052, 2.0743,
                      3.2687, 2.1526, 2.8652, 1.5579, 1.6382, 1.1253, 2.8251, 1.9160]
_WAN22_LATENTS_MEAN = [-0.2289, -0.0052, -0.1323, -0.2339, -0.2799, 0.0174, 0.1838, 0.1557,
                       -0.1382, 0.0542, 0.2813, 0.0891, 0.1570, -0.0098, 0.0375, -0.1825,
                       -0.2246, -0.1207, -0.0698, 0.5109, 0.2665, -0.2108, -0.2158, 0.2502,
                       -0.2055, -0.0322, 0.1109, 0.1567, -0.0729, 0.0899, -0.2799, -0.1230,
                       -0.0313, -0.1649, 0.0117, 0.0723, -0.2839, -0.2083, -0.0520, 0.3748,
                       0.0152, 0.1957, 0.1433, -0.2944, 0.3573, -0.0548, -0.1681, -0.0667]
_WAN22_LATENTS_STD = [0.4765, 1.0364, 0.4514, 1.1677, 0.5313, 0.4990, 0.4818, 0.5013,
                      0.8158, 1.0344, 0.5894, 1.0901, 0.6885, 0.6165, 0.8454, 0.4978,
                      0.5759, 0.3523, 0.7135, 0.6804, 0.5833, 1.4146, 0.8986, 0.5659,
                      0.7069, 0.5338, 0.4889, 0.4917, 0.4069, 0.4999, 0.6866, 0.4093,
                      0.5709, 0.6065, 0.6415, 0.4944, 0.5726, 1.2042, 0.5458, 1.6887,
                      0.3971, 1.0600, 0.3943, 0.5537, 0.5444, 0.4089, 0.7468, 0.7744]
_WAN21_VAE = dict(base_dim=96, z_dim=16, dim_mult=[1, 2, 4, 4], num_res_blocks=2,
                  temperal_downsample=[False, True, True],
                  scale_factor_spatial=8, scale_factor_temporal=4, latents_mean=_WAN21_LATENTS_MEAN,
                  latents_std=_WAN21_LATENTS_STD)

ModelPreset.wan22_ti2v_5b = ModelPreset(
    name="wan22_ti2v_5b", hf_repo="Wan-AI/Wan2.2-TI2V-5B-Diffusers", variant="controlnet", conditioning="ti2v",
    transformer=dict(patch_size=(1, 2, 2), num_attention_heads=24, attention_head_dim=128, in_channels=48,
                     out_channels=48, text_dim=4096, freq_dim=256, ffn_dim=14336, num_layers=30, cross_attn_norm=True,
                     qk_norm="rms_norm_across_heads", eps=1e-6, rope_max_seq_len=1024),
    vae=dict(base_dim=160, decoder_base_dim=256, z_dim=48, dim_mult=[1, 2, 4, 4], num_res_blocks=2,
             temperal_downsample=[False, True, True], is_residual=True, in_channels=12, out_channels=12, patch_size=2,
             scale_factor_spatial=16, scale_factor_temporal=4, latents_mean=_WAN22_LATENTS_MEAN,
             latents_std=_WAN22_LATENTS_STD),
    text_encoder=None, branch_layers=8, branch_stride=3,
    encoder=EncoderSettings(hidden_dim=256, num_res_blocks=2),
    num_frames=49, height=480, width=832, fps=8.0, max_text_len=512, flow_shift=3.0,
)
ModelPreset.wan22_i2v_a14b = ModelPreset(
    name="wan22_i2v_a14b", hf_repo="Wan-AI/Wan2.2-I2V-A14B-Diffusers", variant="controlnet", conditioning="i2v",
    transformer=dict(_WAN_14B, in_channels=36), vae=_WAN21_VAE, text_encoder=None,
    two_experts=True, boundary_ratio=0.9, branch_layers=6, branch_stride=4,
    encoder=EncoderSettings(hidden_dim=256, num_res_blocks=2),
    num_frames=49, height=480, width=832, fps=8.0, max_text_len=512, flow_shift=3.0,
)
ModelPreset.wan21_vace_14b = ModelPreset(
    name="wan21_vace_14b", hf_repo="Wan-AI/Wan2.1-VACE-14B-diffusers", variant="vace", conditioning="vace",
    transformer=dict(_WAN_14B, vace_layers=[0, 5, 10, 15, 20, 25, 30, 35], vace_in_channels=96), vae=_WAN21_VAE,
    text_encoder=None, encoder=EncoderSettings(hidden_dim=256, num_res_blocks=2),
    num_frames=49, height=480, width=832, fps=8.0, max_text_len=512, flow_shift=3.0,
)

PRESETS: dict[str, ModelPreset] = {p.name: p for p in (
    ModelPreset.tiny, ModelPreset.tiny_pca, ModelPreset.tiny_pca_sample, ModelPreset.tiny_pca_sample_residual,
    ModelPreset.tiny_i2v, ModelPreset.tiny_vace,
    ModelPreset.wan22_ti2v_5b, ModelPreset.wan22_i2v_a14b, ModelPreset.wan21_vace_14b)}


def get_preset(name: str) -> ModelPreset:
    """The preset called ``name`` (ValidationError listing the known names otherwise)."""
    if isinstance(name, ModelPreset):
        return name
    if name not in PRESETS:
        raise ValidationError("preset", f"one of {sorted(PRESETS)}", repr(name))
    return PRESETS[name]
