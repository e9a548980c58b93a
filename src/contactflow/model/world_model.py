"""ContactFlowWorldModel: frozen Wan backbone (+ optional second expert) + contact-flow branch +
VAE + text encoder + scheduler; training loss and ``imagine``.

Data flow (ControlNet variant, TI2V conditioning)::

    first frame x0 ──VAE──> z0 (clean, timestep 0)  ┐
    noise eps ──────────────> x_s frames 1..T'-1     ├─> [z0, x_s] ──Wan blocks (frozen)──> v
    contact flow C ──raster──> (7, T, H, W) ──ContactFlowEncoder──> ControlNet copy ──residuals──┘
    text ──UMT5──> text states (cross-attention of both)

The VACE variant replaces the ControlNet copy with the zero-initialized adapter into the VACE
context (``contactflow.model.vace``); the I2V conditioning concatenates ``[x_s, mask, z_cond]``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from contactflow.core.errors import FileFormatError, MissingWeightsError, ValidationError, require
from contactflow.model import flow_matching as fm
from contactflow.model.backbone import vace_forward, wan_forward
from contactflow.model.building import (
    ParameterCounts,
    build_branch,
    build_scheduler,
    build_transformer,
    build_vae,
    check_backbone,
    check_branch,
    count_parameters,
    load_scheduler,
    load_vae,
)
from contactflow.model.configuration_contactflow import ModelPreset, check_clip_size, get_preset
from contactflow.model.controlnet import ContactFlowControlNet
from contactflow.model.decoding import check_decode_mode, render_modes, static_reference
from contactflow.model.loss import latent_weights, masked_mse, pixel_weights
from contactflow.model.sampling import control_video, sample_latents
from contactflow.model.tiny import seeded, tiny_text_encoder
from contactflow.model.vace import ContactFlowVACEAdapter, vace_context

FORMAT_VERSION = 1
MANIFEST = "contactflow.json"
DEFAULT_SAMPLING_STEPS = 30
"""Sampler steps of :meth:`ContactFlowWorldModel.imagine` for a model whose manifest names none."""


class ContactFlowWorldModel:
    """A contact-flow-conditioned Wan video world model.

    Attributes:
        preset: the configuration.
        transformer: the (high-noise, for two experts) Wan backbone, frozen unless trained from scratch.
        branch: ContactFlowControlNet or ContactFlowVACEAdapter for ``transformer``.
        transformer_2, branch_2: the low-noise expert and its own branch (two-expert presets) or None.
        vae: AutoencoderKLWan (frozen).
        text_encoder, tokenizer: UMT5 encoder and its tokenizer (frozen).
        scheduler: the flow-matching sampler (FlowMatchEulerDiscreteScheduler by default).
    """

    def __init__(self, preset: ModelPreset, transformer, branch, vae, text_encoder, tokenizer, scheduler=None,
                 transformer_2=None, branch_2=None):
        self.preset = preset
        self.transformer = transformer
        self.branch = branch
        self.transformer_2 = transformer_2
        self.branch_2 = branch_2
        self.vae = vae
        self.text_encoder = text_encoder
        self.tokenizer = tokenizer
        self.scheduler = scheduler if scheduler is not None else build_scheduler(preset)
        if preset.two_experts and (transformer_2 is None or branch_2 is None):
            raise ValidationError("transformer_2", f"a low-noise expert and its branch for preset {preset.name}",
                                  "None")
        self._null_text: torch.Tensor | None = None
        self.sampling: dict = {}  # the manifest's "sampling" (``steps``: see default_steps)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_preset(cls, preset: ModelPreset | str, seed: int = 0, device: str | torch.device = "cpu"
                    ) -> ContactFlowWorldModel:
        """A model with random weights (all components built in code).

        For real-size presets pass ``device="meta"`` to build shapes only (parameter counts, memory
        estimates); there is no text encoder then (it comes from the checkpoint).
        """
        preset = get_preset(preset)
        with torch.device(device):
            transformer = seeded(seed, lambda: build_transformer(preset))
            branch = seeded(seed + 1, lambda: build_branch(preset, transformer))
            transformer_2 = branch_2 = None
            if preset.two_experts:
                transformer_2 = seeded(seed + 2, lambda: build_transformer(preset))
                branch_2 = seeded(seed + 3, lambda: build_branch(preset, transformer_2))
            vae = seeded(seed + 4, lambda: build_vae(preset))
            text_encoder = tokenizer = None
            if preset.text_encoder is not None:
                text_encoder, tokenizer = tiny_text_encoder(preset.text_encoder, seed + 5)
        model = cls(preset, transformer, branch, vae, text_encoder, tokenizer, None, transformer_2, branch_2)
        model.freeze()
        return model

    @classmethod
    def from_pretrained(cls, path: str | Path, preset: ModelPreset | str | None = None,
                        base: str | Path | None = None, device: str | torch.device = "cpu",
                        dtype: torch.dtype = torch.float32) -> ContactFlowWorldModel:
        """Load a model.

        ``path`` is either one of our checkpoints (a directory with ``contactflow.json``; its
        backbone comes from the directory itself or, for branch-only checkpoints, from ``base``)
        or a diffusers Wan directory (``Wan-AI/...-Diffusers`` layout: ``transformer/``, ``vae/``,
        ``text_encoder/``, ``tokenizer/``), in which case ``preset`` names the configuration and
        a fresh zero-initialized branch is made from the backbone.

        Raises:
            MissingWeightsError: the directory (or a needed component) is absent.
            ValidationError: the checkpoint was made for another preset than ``preset``.
        """
        path = Path(path)
        manifest = path / MANIFEST
        if manifest.is_file():
            try:
                meta = json.loads(manifest.read_text())
                saved = ModelPreset.from_dict(meta["preset"])
            except (json.JSONDecodeError, KeyError, TypeError) as exc:
                raise FileFormatError(manifest, f"not a contactflow model manifest ({exc})") from exc
            if meta.get("format_version", 0) > FORMAT_VERSION:
                raise FileFormatError(manifest, f"format version {meta['format_version']} is newer than "
                                                f"this contactflow ({FORMAT_VERSION})")
            if preset is not None and get_preset(preset).name != saved.name:
                raise ValidationError("preset", f"a checkpoint for preset '{get_preset(preset).name}'",
                                      f"a checkpoint for preset '{saved.name}'", manifest)
            backbone_dir = path if (path / "transformer").is_dir() else (Path(base) if base else None)
            if backbone_dir is None:
                raise MissingWeightsError(saved.hf_repo or saved.name, saved.default_weights_dir(),
                                          f"https://huggingface.co/{saved.hf_repo}",
                                          hint=f"{path} holds only the branch; pass base=<Wan directory>")
            model = cls._load(saved, backbone_dir, path, device, dtype)
            model.sampling = dict(meta.get("sampling") or {})
            return model
        if preset is None:
            raise MissingWeightsError("contactflow world model", manifest, "`contactflow train` output or a "
                                      "Wan diffusers directory with preset=...")
        preset = get_preset(preset)
        return cls._load(preset, path, None, device, dtype)

    @classmethod
    def _load(cls, preset: ModelPreset, backbone_dir: Path, branch_dir: Path | None, device, dtype):
        from diffusers import WanTransformer3DModel, WanVACETransformer3DModel

        source = f"https://huggingface.co/{preset.hf_repo}" if preset.hf_repo else "`contactflow train`"

        def need(sub: str) -> Path:
            p = backbone_dir / sub
            if not p.is_dir() or (sub != "tokenizer" and not (p / "config.json").is_file()):
                raise MissingWeightsError(preset.hf_repo or preset.name, p, source,
                                          hint=f"expected the {preset.hf_repo or preset.name} diffusers layout")
            return p

        if not backbone_dir.is_dir():
            raise MissingWeightsError(preset.hf_repo or preset.name, backbone_dir, source)
        required = ["transformer", "vae"] + (["transformer_2"] if preset.two_experts else [])
        required += ["text_encoder", "tokenizer"] if preset.text_encoder is None else []
        for sub in required:  # fail before loading gigabytes
            need(sub)
        tcls = WanVACETransformer3DModel if preset.variant == "vace" else WanTransformer3DModel
        transformer = tcls.from_pretrained(need("transformer"), torch_dtype=dtype)
        check_backbone(preset, transformer, backbone_dir / "transformer")
        transformer_2 = None
        if preset.two_experts:
            transformer_2 = tcls.from_pretrained(need("transformer_2"), torch_dtype=dtype)
            check_backbone(preset, transformer_2, backbone_dir / "transformer_2")
        vae = load_vae(need("vae"))
        if preset.text_encoder is None:
            from transformers import AutoTokenizer, UMT5EncoderModel

            text_encoder = UMT5EncoderModel.from_pretrained(need("text_encoder"), dtype=dtype)
            tokenizer = AutoTokenizer.from_pretrained(need("tokenizer"))
        elif (backbone_dir / "text_encoder").is_dir():
            from transformers import ByT5Tokenizer, UMT5EncoderModel

            text_encoder = UMT5EncoderModel.from_pretrained(backbone_dir / "text_encoder", dtype=dtype)
            tokenizer = ByT5Tokenizer()
        else:
            text_encoder, tokenizer = tiny_text_encoder(preset.text_encoder)
        scheduler = load_scheduler(backbone_dir / "scheduler", preset)
        bcls = ContactFlowVACEAdapter if preset.variant == "vace" else ContactFlowControlNet
        branches = []
        for sub, tr in (("branch", transformer), ("branch_2", transformer_2)):
            if tr is None:
                branches.append(None)
            elif branch_dir is not None and (branch_dir / sub).is_dir():
                b = bcls.from_pretrained(branch_dir / sub, torch_dtype=dtype)
                check_branch(preset, b, tr, branch_dir / sub)
                branches.append(b)
            else:
                branches.append(build_branch(preset, tr))
        model = cls(preset, transformer, branches[0], vae, text_encoder, tokenizer, scheduler, transformer_2,
                    branches[1])
        if branch_dir is not None and (branch_dir / "lora").is_dir():
            model.load_lora(branch_dir / "lora")
        model.to(device)
        model.freeze()
        return model

    # ------------------------------------------------------------------ bookkeeping
    def modules(self) -> dict:
        """Name -> torch module of every present component."""
        names = ("transformer", "transformer_2", "branch", "branch_2", "vae", "text_encoder")
        return {n: getattr(self, n) for n in names if getattr(self, n) is not None}

    def to(self, device=None, dtype=None) -> ContactFlowWorldModel:
        """Move networks (VAE stays fp32: Wan's VAE is run in fp32)."""
        for name, m in self.modules().items():
            if dtype is None or name == "vae":
                m.to(device)
            else:
                m.to(device=device, dtype=dtype)
        self._null_text = None
        return self

    @property
    def device(self) -> torch.device:
        return next(self.transformer.parameters()).device

    def freeze(self) -> None:
        """Freeze every component (training unfreezes what it trains) and set eval mode."""
        for m in self.modules().values():
            m.requires_grad_(False)
            m.eval()

    def experts(self) -> list[tuple]:
        """(transformer, branch, s_low, s_high): the noise-level range each expert handles."""
        if not self.preset.two_experts:
            return [(self.transformer, self.branch, 0.0, 1.0 + 1e-6)]
        b = float(self.preset.boundary_ratio)
        return [(self.transformer, self.branch, b, 1.0 + 1e-6), (self.transformer_2, self.branch_2, 0.0, b)]

    def parameter_counts(self) -> ParameterCounts:
        """Counts of backbone (both experts), branch (both), VAE and text encoder parameters."""
        return ParameterCounts(
            backbone=count_parameters(self.transformer) + count_parameters(self.transformer_2),
            branch=count_parameters(self.branch) + count_parameters(self.branch_2),
            vae=count_parameters(self.vae),
            text_encoder=None if self.text_encoder is None else count_parameters(self.text_encoder))

    def save_pretrained(self, path: str | Path, include_backbone: bool = True, extra: dict | None = None) -> Path:
        """Write a checkpoint directory (safetensors + configs + ``contactflow.json``).

        ``include_backbone=False`` writes only the branch (and LoRA) for use with ``base=`` on load.
        """
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        parts = {"branch": self.branch, "branch_2": self.branch_2}
        if include_backbone:
            parts.update(transformer=self.transformer, transformer_2=self.transformer_2, vae=self.vae,
                         text_encoder=self.text_encoder)
        for name, module in parts.items():
            if module is None:
                continue
            if name.startswith("transformer") and getattr(module, "peft_config", None):
                raise ValidationError("include_backbone", "False for a LoRA-adapted backbone (LoRA is saved apart)",
                                      "True")
            module.save_pretrained(path / name)
        if include_backbone:
            self.scheduler.save_pretrained(path / "scheduler")
        if getattr(self.transformer, "peft_config", None):
            self.save_lora(path / "lora")
        meta = {"format_version": FORMAT_VERSION, "preset": self.preset.to_dict(),
                "components": sorted(k for k, v in parts.items() if v is not None),
                **({"sampling": self.sampling} if self.sampling else {}), **(extra or {})}
        (path / MANIFEST).write_text(json.dumps(meta, indent=2))
        return path

    # ------------------------------------------------------------------ LoRA
    def add_lora(self, rank: int, alpha: float | None = None,
                 target_modules=("to_q", "to_k", "to_v", "to_out.0")) -> None:
        """Attach a peft LoRA adapter to the backbone(s) attention projections."""
        peft = require("peft", "model", "LoRA on the Wan backbone")
        config = peft.LoraConfig(r=rank, lora_alpha=alpha or rank, target_modules=list(target_modules),
                                 init_lora_weights=True)
        for tr in (self.transformer, self.transformer_2):
            if tr is not None:
                tr.add_adapter(config)

    def save_lora(self, path: Path) -> None:
        from peft.utils import get_peft_model_state_dict

        path.mkdir(parents=True, exist_ok=True)
        for name, tr in (("transformer", self.transformer), ("transformer_2", self.transformer_2)):
            if tr is not None and getattr(tr, "peft_config", None):
                state = {k: v.detach().cpu().contiguous() for k, v in get_peft_model_state_dict(tr).items()}
                save_file(state, str(path / f"{name}.safetensors"))
                cfg = tr.peft_config["default"]
                (path / f"{name}.json").write_text(json.dumps({"r": cfg.r, "lora_alpha": cfg.lora_alpha,
                                                               "target_modules": sorted(cfg.target_modules)}))

    def load_lora(self, path: Path) -> None:
        from peft.utils import set_peft_model_state_dict

        cfg = json.loads((path / "transformer.json").read_text())
        self.add_lora(cfg["r"], cfg["lora_alpha"], cfg["target_modules"])
        for name, tr in (("transformer", self.transformer), ("transformer_2", self.transformer_2)):
            if tr is not None and (path / f"{name}.safetensors").is_file():
                set_peft_model_state_dict(tr, load_file(str(path / f"{name}.safetensors")))

    # ------------------------------------------------------------------ encoders
    @torch.no_grad()
    def encode_prompt(self, prompts: list[str]) -> torch.Tensor:
        """(B, max_text_len, text_dim) UMT5 states, zero after each prompt's tokens (as Wan does)."""
        tok = self.tokenizer(list(prompts), padding="max_length", max_length=self.preset.max_text_len,
                             truncation=True, add_special_tokens=True, return_attention_mask=True, return_tensors="pt")
        ids, mask = tok.input_ids.to(self.device), tok.attention_mask.to(self.device)
        states = self.text_encoder(ids, mask).last_hidden_state
        states = states * mask.unsqueeze(-1).to(states.dtype)
        return states.to(self.transformer.dtype)

    def _latent_stats(self, like: torch.Tensor):
        c = self.vae.config
        z = self.preset.z_dim
        mean = torch.tensor(c.latents_mean, dtype=torch.float32, device=like.device).view(1, z, 1, 1, 1)
        std = torch.tensor(c.latents_std, dtype=torch.float32, device=like.device).view(1, z, 1, 1, 1)
        return mean, std

    @torch.no_grad()
    def encode_video(self, video: torch.Tensor) -> torch.Tensor:
        """(B, 3, T, H, W) video in [-1, 1] -> (B, z, T', H', W') normalized latents (posterior mode)."""
        check_clip_size(self.preset, video.shape[2], video.shape[3], video.shape[4], "video")
        vae_param = next(self.vae.parameters())
        latents = self.vae.encode(video.to(vae_param)).latent_dist.mode().float()
        mean, std = self._latent_stats(latents)
        return (latents - mean) / std

    @torch.no_grad()
    def decode_latents(self, latents: torch.Tensor) -> torch.Tensor:
        """(B, z, T', H', W') normalized latents -> (B, 3, T, H, W) video in [-1, 1]."""
        mean, std = self._latent_stats(latents)
        vae_param = next(self.vae.parameters())
        video = self.vae.decode((latents.float() * std + mean).to(vae_param)).sample
        return video.float().clamp(-1.0, 1.0)

    @torch.no_grad()
    def condition_latents(self, video: torch.Tensor) -> dict[str, torch.Tensor]:
        """Everything the VAE contributes for a clip: target latents and first-frame conditioning.

        Args:
            video: (B, 3, T, H, W) in [-1, 1].

        Returns:
            ``latents`` (B, z, T', H', W') and, for i2v, ``cond`` (latents of [frame 0, zeros]); for
            vace, ``inactive`` (same as cond) and ``reactive`` (latents of an all-zero clip).
        """
        out = {"latents": self.encode_video(video)}
        # a reference frame is not the clip's: training encodes the batch's own (never stored with the latents)
        out.update({k: v for k, v in self.first_frame_latents(video[:, :, :1], video.shape[2]).items() if k != "ref"})
        return out

    @torch.no_grad()
    def first_frame_latents(self, first_frame: torch.Tensor, num_frames: int,
                            reference: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Conditioning latents of a (B, 3, 1, H, W) first frame for a clip of ``num_frames``; with
        ``preset.reference_frame`` also ``ref``, the latent of ``reference`` (B, 3, 1, H, W; None:
        the first frame)."""
        if self.preset.conditioning == "ti2v":
            out = {"z0": self.encode_video(first_frame)}
            if self.preset.reference_frame:
                out["ref"] = out["z0"] if reference is None else self.encode_video(reference)
            return out
        B, _, _, H, W = first_frame.shape
        zeros = first_frame.new_zeros(B, 3, num_frames - 1, H, W)
        cond = self.encode_video(torch.cat([first_frame, zeros], dim=2))
        out = {"cond": cond, "z0": cond[:, :, :1]}
        if self.preset.conditioning == "vace":
            out["reactive"] = self.encode_video(first_frame.new_zeros(B, 3, num_frames, H, W))
        return out

    # ------------------------------------------------------------------ the network
    def velocity(self, noisy: torch.Tensor, sigma: torch.Tensor, cond: dict[str, torch.Tensor],
                 text: torch.Tensor, control: torch.Tensor, control_scale: float = 1.0) -> torch.Tensor:
        """The predicted velocity ``eps - z`` (Wan convention) on the latent grid.

        Args:
            noisy: (B, z, T', H', W') ``x_s``; latent frame 0 is ignored (z0 is used there).
            sigma: (B,) noise levels s in [0, 1].
            cond: first-frame latents from :meth:`first_frame_latents` / :meth:`condition_latents`
                (``z0``; ``cond`` for i2v; ``cond`` and ``reactive`` for vace).
            text: (B, L, text_dim) prompt states.
            control: (B, 7, T, H, W) rasterized contact flow, T = 4 (T' - 1) + 1.
            control_scale: scales the branch output (0 = no control).

        Returns:
            (B, z, T', H', W') velocity; frame 0 is meaningless (excluded from loss, overwritten).
        """
        out = torch.zeros_like(noisy, dtype=torch.float32)
        for transformer, branch, lo, hi in self.experts():
            pick = (sigma >= lo) & (sigma < hi)
            if not bool(pick.any()):
                continue
            idx = pick.nonzero().squeeze(1)
            sub = {k: v[idx] for k, v in cond.items()}
            v = self._expert_velocity(transformer, branch, noisy[idx], sigma[idx], sub, text[idx], control[idx],
                                      control_scale).float()
            if self.preset.prediction == "sample":
                v = fm.velocity_from_sample(noisy[idx].float(), v, sigma[idx])
            out[idx] = v
        return out

    def to_model_space(self, latents: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
        """Normalized latents -> what the network generates (``z_t - z_0`` for frames t >= 1 with
        ``preset.residual_latents``; frame 0 stays ``z_0``)."""
        if not self.preset.residual_latents:
            return latents
        out = latents.clone()
        out[:, :, 1:] -= z0.to(latents)
        return out

    def from_model_space(self, x: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`to_model_space`; latent frame 0 becomes ``z0``."""
        out = x.clone()
        if self.preset.residual_latents:
            out[:, :, 1:] += z0.to(x)
        out[:, :, :1] = z0.to(x)
        return out

    def _expert_velocity(self, transformer, branch, noisy, sigma, cond, text, control, control_scale):
        dtype = transformer.dtype
        t = fm.timesteps_of(sigma).to(dtype)
        mode = self.preset.conditioning
        if mode == "ti2v":
            x = torch.cat([cond["z0"].to(noisy), noisy[:, :, 1:]], dim=2)
            _, _, T, H, W = x.shape
            p = self.preset.patch
            tokens_per_frame = (H // p[1]) * (W // p[2])
            t = t[:, None].repeat(1, T * tokens_per_frame)
            t[:, :tokens_per_frame] = 0.0  # z0 tokens are clean
            if self.preset.reference_frame:
                return self._reference_velocity(transformer, branch, x.to(dtype), t, cond["ref"].to(dtype), text,
                                                control.to(dtype), control_scale, tokens_per_frame)
        elif mode == "i2v":
            B, _, T, H, W = noisy.shape
            mask = torch.zeros(B, self.preset.vae_temporal, T, H, W, dtype=noisy.dtype, device=noisy.device)
            mask[:, :, 0] = 1.0
            x = torch.cat([noisy, mask, cond["cond"].to(noisy)], dim=1)
        else:
            x = noisy
        x = x.to(dtype)
        control = control.to(dtype)
        if mode == "vace":
            context = vace_context(cond["cond"], cond["reactive"], self.preset.vae_spatial).to(dtype)
            extra = branch(control, conditioning_scale=control_scale)
            return vace_forward(transformer, x, t, text, context, extra_context_tokens=extra)
        residuals = branch(x, t, text, control, conditioning_scale=control_scale)
        return wan_forward(transformer, x, t, text, block_residuals=residuals,
                           residual_stride=self.preset.branch_stride)

    def _reference_velocity(self, transformer, branch, x, t, ref, text, control, control_scale, tokens_per_frame):
        """``preset.reference_frame``: the branch sees the clip; the backbone sees the clip and then
        the clean reference frame (its tokens last, timestep 0, no control residual); the
        reference's output frame is dropped."""
        residuals = branch(x, t, text, control, conditioning_scale=control_scale)
        residuals = [torch.nn.functional.pad(r, (0, 0, 0, tokens_per_frame)) for r in residuals]
        t_ref = torch.cat([t, t.new_zeros(t.shape[0], tokens_per_frame)], dim=1)
        out = wan_forward(transformer, torch.cat([x, ref], dim=2), t_ref, text, block_residuals=residuals,
                          residual_stride=self.preset.branch_stride)
        return out[:, :, :-1]

    # ------------------------------------------------------------------ training
    def training_loss(self, latents: torch.Tensor, cond: dict[str, torch.Tensor], control: torch.Tensor,
                      agent_mask: torch.Tensor, text: torch.Tensor, control_dropout: float = 0.1,
                      sigma_shift: float = 1.0, sigma_distribution: str = "uniform",
                      loss_reduce: str = "mean", object_mask: torch.Tensor | None = None,
                      object_weight: float = 1.0) -> dict[str, torch.Tensor]:
        """Masked flow-matching loss of one batch (uses the global torch RNG: resumable).

        Args:
            latents: (B, z, T', H', W') clean normalized latents of the clip.
            cond: first-frame conditioning latents (see :meth:`condition_latents`).
            control: (B, 7, T, H, W) rasterized contact flow; zeroed per sample with probability
                ``control_dropout`` (classifier-free guidance on the control).
            agent_mask: (B, T, H, W) 1 on the actor (excluded from the loss).
            text: (B, L, text_dim) prompt states.
            object_mask, object_weight: the manipulated object's (B, T, H, W) pixels weigh
                ``object_weight`` in the loss (:func:`contactflow.model.loss.pixel_weights`).

        Returns:
            ``loss`` (scalar) and ``sigma`` (B,).
        """
        B = latents.shape[0]
        if control.shape[-2:] != agent_mask.shape[-2:] or control.shape[2] != agent_mask.shape[1]:
            raise ValidationError("control", f"(B, 7, {agent_mask.shape[1]}, {agent_mask.shape[2]}, "
                                             f"{agent_mask.shape[3]}) matching the clip", f"{tuple(control.shape)}")
        latents = self.to_model_space(latents, cond["z0"])
        sigma = fm.sample_sigmas(B, sigma_shift, sigma_distribution, device=latents.device)
        noise = torch.randn_like(latents)
        noisy = fm.add_noise(latents, noise, sigma)
        target = fm.velocity_target(latents, noise)
        if control_dropout > 0:
            keep = (torch.rand(B, device=latents.device) >= control_dropout).to(control.dtype)
            control = control * keep.view(B, 1, 1, 1, 1)
        pred = self.velocity(noisy, sigma, cond, text, control)
        weights = latent_weights(pixel_weights(agent_mask, control, object_mask, object_weight),
                                 self.preset.vae_temporal,
                                 self.preset.vae_spatial, loss_reduce)
        return {"loss": masked_mse(pred, target, weights), "sigma": sigma}

    # ------------------------------------------------------------------ imagination
    def null_text(self, batch: int) -> torch.Tensor:
        if self._null_text is None:
            self._null_text = self.encode_prompt([""])
        return self._null_text.expand(batch, -1, -1)

    @property
    def default_steps(self) -> int:
        """Sampler steps when ``imagine`` is given none: the manifest's ``sampling.steps`` (set
        when the model is packaged: what it was evaluated with), else :data:`DEFAULT_SAMPLING_STEPS`."""
        return int(self.sampling.get("steps", DEFAULT_SAMPLING_STEPS))

    def resolve_steps(self, steps: int | None) -> int:
        return self.default_steps if steps is None else int(steps)

    @torch.no_grad()
    def imagine(self, first_frame, contact_flow, prompt: str | None = None, steps: int | None = None,
                guidance: float = 1.0, seed: int = 0, splat_radius: int = 0, camera=None,
                control_scale: float = 1.0, return_latents: bool = False, decode: str = "direct",
                reference_frame=None):
        """Imagine the clip that follows ``first_frame`` under ``contact_flow``.

        Args:
            first_frame: (H, W, 3) uint8 image; (H, W) must fit the patch grid; or (K, H, W, 3),
                one first frame per candidate (e.g. chained clips of K candidates in one call).
            contact_flow: a ContactFlow (rasterized at (H, W) through its camera, or ``camera``), a
                list of K ContactFlows (K candidates for one scene), or a control video as an array
                (T, 7, H, W) / (K, T, 7, H, W) float32.
            prompt: text prompt ("" when None).
            steps: sampler steps (None: :attr:`default_steps`, the model's own). A model that
                predicts the sample (``preset.prediction``) imagined in one step gives its estimate
                of the clean clip's expectation given the first frame and the control (sharp
                where the future is certain, blurred where it is not) rather than one sample.
            guidance: classifier-free guidance on the control: ``v_uncond + g (v_cond - v_uncond)``
                with the control zeroed for ``v_uncond``; 1 = no guidance (one pass per step).
            seed: noise seed (same seed, same result).
            splat_radius: raster splat radius when rasterizing ContactFlows.
            decode: ``"direct"``: frames are the VAE decoding of the sampled latents; or
                ``"first_frame_residual"``: ``S + D(z) - D(E(S))`` with ``S`` the static clip that
                repeats the real first frame, i.e. only the decoded change from the static scene
                is added to the real (sharp) first frame, so the VAE's reconstruction error of
                whatever did not move cancels (helps weak VAEs such as the tiny demo's; not the
                paper's setting). The reference is the round trip of the whole static clip, not
                ``z0`` repeated: a causal Wan VAE codes the same content differently in frame 0
                (one frame) and in later latent frames (four frames each).
                ``"first_frame_composite"``: the real first frame where the model shows no change
                and the direct decoding where it does; the change is the model's own,
                ``|D(z) - D(E(S))|`` (no ground truth), turned into a soft gate between
                ``COMPOSITE_GATE`` (fraction of full intensity) and grown by ``COMPOSITE_GROW``
                pixels (see :func:`composite_with_first_frame`). Like pasting back the unmasked
                region in inpainting, except the model predicts the mask; for weak VAEs whose
                reconstruction of a static background is the error floor (not the paper's setting).
            reference_frame: for a model with ``preset.reference_frame``: the scene before the actor
                reached the object, shaped as ``first_frame`` (None: the first frame itself, right
                when the first frame is the scene's start); other models ignore it.

        Returns:
            (T, H, W, 3) uint8, or (K, T, H, W, 3) for a list / 5-D control.
        """
        check_decode_mode(decode)
        first = np.asarray(first_frame)
        per_candidate = first.ndim == 4
        if not (first.ndim in (3, 4) and first.shape[-1] == 3):
            raise ValidationError("first_frame", "an (H, W, 3) image or (K, H, W, 3) images (one per candidate)",
                                  f"shape {first.shape}")
        H, W = first.shape[-3:-1]
        batched = isinstance(contact_flow, (list, tuple)) or (
            isinstance(contact_flow, (np.ndarray, torch.Tensor)) and np.ndim(contact_flow) == 5)
        control = control_video(contact_flow, H, W, camera=camera, splat_radius=splat_radius)
        check_clip_size(self.preset, control.shape[2], H, W, "imagine")
        if per_candidate and len(first) != control.shape[0]:
            raise ValidationError("first_frame", f"{control.shape[0]} first frames (one per candidate)",
                                  f"{len(first)}")
        x = sample_latents(self, first, control, prompt, self.resolve_steps(steps), guidance, seed, control_scale,
                           reference=None if reference_frame is None else np.asarray(reference_frame))
        if return_latents:
            return x
        if per_candidate:
            if decode == "direct":
                return self.render(x, first[0], decode)
            return np.concatenate([self.render(x[k:k + 1], first[k], decode) for k in range(len(first))])
        frames = self.render(x, first, decode)
        return frames if batched else frames[0]

    @torch.no_grad()
    def render(self, latents: torch.Tensor, first_frame: np.ndarray, decode: str = "direct",
               static: torch.Tensor | None = None) -> np.ndarray:
        """Decode sampled latents (K, z, T', H', W') into (K, T, H, W, 3) uint8 frames.

        Args:
            first_frame: (H, W, 3) uint8, the real first frame (used by the ``"first_frame_*"`` modes).
            decode: one of ``DECODE_MODES`` (see :meth:`imagine`).
            static: :meth:`static_reference` of ``first_frame``, when already computed.
        """
        return self.render_modes(latents, first_frame, (decode,), static)[decode]

    def render_modes(self, latents: torch.Tensor, first_frame: np.ndarray, decodes: tuple[str, ...],
                     static: torch.Tensor | None = None) -> dict:
        """:meth:`render` under several decodings (``model.decoding.render_modes``); ``{mode: frames}``."""
        return render_modes(self, latents, first_frame, decodes, static)

    def static_reference(self, first_frame: np.ndarray, num_frames: int) -> torch.Tensor:
        """``D(E(S))`` of the static clip repeating ``first_frame`` (``model.decoding.static_reference``)."""
        return static_reference(self, first_frame, num_frames)

    def control_video(self, contact_flow, height: int, width: int, camera=None, splat_radius: int = 0) -> torch.Tensor:
        """(K, 7, T, H, W) float32 control from ContactFlow(s) or a control array (``model.sampling.control_video``)."""
        return control_video(contact_flow, height, width, camera, splat_radius)
