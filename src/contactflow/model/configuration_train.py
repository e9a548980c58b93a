"""TrainConfig: everything `contactflow train` needs, as one documented dataclass (YAML/JSON-able)."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from contactflow.core.errors import FileFormatError, ValidationError, require
from contactflow.model.configuration_contactflow import PRESETS
from contactflow.model.dataset import ClipDataConfig

TRAINABLE = ("branch", "all")
TRACKERS = ("tensorboard", "wandb", "none")
PRECISIONS = ("no", "bf16", "fp16")
LR_SCHEDULES = ("constant", "cosine")
SOURCE_FIELDS = ("flow_dir", "episodes", "dataset_options", "camera", "ground_truth_key", "latents_dir")
"""ClipDataConfig fields that belong to one dataset: an extra source does not inherit them from ``data``."""


@dataclass
class TrainConfig:
    """A training run.

    Attributes:
        preset: model preset name (``tiny``, ``wan22_ti2v_5b`` ...).
        weights: Wan diffusers directory (real presets) or one of our checkpoints to start from;
            None builds random weights (tiny presets only).
        data: the clips.
        output_dir: checkpoints (``checkpoint-<step>/``), ``final/`` and ``train_log.jsonl``.
        max_steps: optimizer steps.
        batch_size: clips per device per step.
        gradient_accumulation: micro-batches per optimizer step.
        learning_rate: AdamW learning rate.
        weight_decay: AdamW weight decay.
        warmup_steps: linear warm-up, then ``lr_schedule``.
        lr_schedule: ``"constant"`` or ``"cosine"`` (from the peak down to ``min_lr_ratio`` x peak at
            ``max_steps``).
        min_lr_ratio: the cosine schedule's final learning rate as a fraction of the peak.
        max_grad_norm: gradient clipping (0 = off).
        mixed_precision: ``"no"``, ``"bf16"`` (GPU) or ``"fp16"``.
        gradient_checkpointing: recompute block activations in backward (memory for compute).
        trainable: ``"branch"`` (frozen backbone: the paper's setting) or ``"all"`` (backbone too:
            only for the tiny demo, whose backbone is random).
        lora_rank: LoRA rank on the backbone's attention (0 = no LoRA); LoRA params are trained.
        lora_alpha: LoRA alpha (default = rank).
        control_dropout: probability of zeroing a clip's control (classifier-free guidance).
        control_augment: probability of cutting or growing a clip's contact footprint
            (:func:`contactflow.model.augment.jitter_footprint`; 0 = off, the committed models').
        use_control: False trains the same architecture with the control always zeroed (the
            "no contact flow" ablation).
        sigma_shift: timestep shift of the training noise levels.
        sigma_distribution: ``"uniform"`` or ``"logit_normal"``.
        loss_reduce: ``"mean"`` or ``"min"``: how pixel weights reduce to the latent grid.
        object_weight: loss weight of the manipulated object's pixels (segmentation labels
            ``object/``) relative to the rest of the scene; 1 = the paper's loss. The demo's object
            is ~1% of the frame and is what the world model must carry.
        checkpoint_every: save a resumable checkpoint every n steps (0 = only at the end).
        keep_checkpoints: how many step checkpoints to keep.
        log_every: steps between loss-log lines.
        seed: seeds data order, noise, dropout and random init.
        resume: ``"latest"``, a checkpoint directory, or None.
        num_workers: data-loader workers.
        num_threads: torch CPU threads (1 on shared machines).
        time_limit_s: stop (and save) after this many seconds of training (0 = no limit).
        log_with: experiment tracker of accelerate: ``"tensorboard"`` (default; event files in
            ``output_dir/tensorboard``, ``tensorboard --logdir output_dir``), ``"wandb"`` or ``"none"``
            (the JSONL log is always written).
        validate_every: every n steps, imagine held-out windows and log agent-masked PSNR/SSIM and
            the clips (0 = never).
        validation_episodes: episode ids or indices held out for validation (their first window each).
        validation_clips: at most this many validation windows.
        validation_steps: sampler steps of the validation rollouts (few: a progress signal, not a score).
        extra_sources: more training sources mixed with ``data``: each a dict of ``data`` fields
            (``source`` required). The fields that describe one dataset (``SOURCE_FIELDS``:
            ``flow_dir``, ``episodes``, ``dataset_options``, ``camera``, ``ground_truth_key``,
            ``latents_dir``) are the source's own (default: none, all, detected, the first static
            camera ...); every other field (clip size, strides, ``no_agent_mask`` ...) is ``data``'s
            unless the source sets it. E.g. a human-demonstration dataset with its extraction
            output beside a robot dataset (the paper's all-mix). :meth:`source_configs`.
        mix: sampling weights, ``data`` first then ``extra_sources`` (normalized; None: equal).
        first_frame_object_dropout: with a reference frame: the chance per clip that the object is
            painted out of the first frame the model is given (``augment.hide_first_frame_object``),
            so its look can only come from the reference.
        reference_frame: train the model with a reference frame (``ModelPreset.reference_frame``:
            the episode's frame 0 as one more clean latent frame); switches it on for a checkpoint
            trained without (its weights load unchanged) and makes the data hold the reference.
    """

    preset: str = "tiny"
    weights: str | None = None
    data: ClipDataConfig = field(default_factory=ClipDataConfig)
    output_dir: str = "runs/contactflow"
    max_steps: int = 1000
    batch_size: int = 4
    gradient_accumulation: int = 1
    learning_rate: float = 1e-4
    weight_decay: float = 0.0
    warmup_steps: int = 50
    lr_schedule: str = "constant"
    min_lr_ratio: float = 0.1
    max_grad_norm: float = 1.0
    mixed_precision: str = "no"
    gradient_checkpointing: bool = False
    trainable: str = "branch"
    lora_rank: int = 0
    lora_alpha: float | None = None
    control_dropout: float = 0.1
    control_augment: float = 0.0
    use_control: bool = True
    sigma_shift: float = 1.0
    sigma_distribution: str = "uniform"
    loss_reduce: str = "mean"
    object_weight: float = 1.0
    checkpoint_every: int = 500
    keep_checkpoints: int = 2
    log_every: int = 10
    seed: int = 0
    resume: str | None = None
    num_workers: int = 0
    num_threads: int = 1
    time_limit_s: float = 0.0
    log_with: str = "tensorboard"
    validate_every: int = 0
    validation_episodes: list | None = None
    validation_clips: int = 2
    validation_steps: int = 8
    extra_sources: list = field(default_factory=list)
    mix: list | None = None
    reference_frame: bool = False
    first_frame_object_dropout: float = 0.0

    def __post_init__(self):
        if isinstance(self.data, dict):
            self.data = ClipDataConfig(**{**self.preset_clip(self.preset), **self.data})
        if self.reference_frame and not self.data.reference_frame:
            self.data = dataclasses.replace(self.data, reference_frame=True)
        if self.trainable not in TRAINABLE:
            raise ValidationError("trainable", f"one of {TRAINABLE}", repr(self.trainable))
        if self.mixed_precision not in PRECISIONS:
            raise ValidationError("mixed_precision", f"one of {PRECISIONS}", repr(self.mixed_precision))
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValidationError("lr_schedule", f"one of {LR_SCHEDULES}", repr(self.lr_schedule))
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ValidationError("min_lr_ratio", "a fraction in [0, 1]", repr(self.min_lr_ratio))
        if not (self.object_weight > 0 and self.object_weight < float("inf")):
            raise ValidationError("object_weight", "a positive finite loss weight", repr(self.object_weight))
        if not 0.0 <= self.control_dropout < 1.0:
            raise ValidationError("control_dropout", "a probability in [0, 1)", repr(self.control_dropout))
        if not 0.0 <= self.first_frame_object_dropout <= 1.0:
            raise ValidationError("first_frame_object_dropout", "a probability in [0, 1]",
                                  repr(self.first_frame_object_dropout))
        if self.first_frame_object_dropout > 0 and not self.reference_frame:
            raise ValidationError("first_frame_object_dropout", "0 unless reference_frame is true (without a "
                                  "reference the hidden object's look is nowhere)",
                                  repr(self.first_frame_object_dropout))
        if not 0.0 <= self.control_augment <= 1.0:
            raise ValidationError("control_augment", "a probability in [0, 1]", repr(self.control_augment))
        if self.log_with not in TRACKERS:
            raise ValidationError("log_with", f"one of {TRACKERS}", repr(self.log_with))
        if self.validate_every and not self.validation_episodes:
            raise ValidationError("validation_episodes", "held-out episode ids when validate_every > 0", "none")
        allowed = {f.name for f in dataclasses.fields(ClipDataConfig)}
        for i, src in enumerate(self.extra_sources):
            bad = sorted(set(src) - allowed) if isinstance(src, dict) else ["(not a mapping)"]
            if bad:
                raise ValidationError(f"extra_sources[{i}]", f"ClipDataConfig fields {sorted(allowed)}", f"{bad}")
            if not src.get("source"):
                raise ValidationError(f"extra_sources[{i}].source", "a dataset path", repr(src.get("source")))
        if self.mix is not None:
            if len(self.mix) != 1 + len(self.extra_sources):
                raise ValidationError("mix", f"{1 + len(self.extra_sources)} weights, one per data source (data, "
                                      "then each of extra_sources; --data A --data B --mix 0.7,0.3)",
                                      f"{len(self.mix)} weights {list(self.mix)}")
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0
                       for x in self.mix) or sum(self.mix) <= 0:
                raise ValidationError("mix", "non-negative finite weights with a positive sum", f"{list(self.mix)}")
        for name in ("max_steps", "batch_size", "gradient_accumulation"):
            if int(getattr(self, name)) < 1:
                raise ValidationError(name, "a positive integer", repr(getattr(self, name)))
        for name in ("learning_rate", "weight_decay", "max_grad_norm", "time_limit_s", "lora_alpha"):
            v = getattr(self, name, 0.0)
            if v is not None and (not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0
                                  or (name == "learning_rate" and v == 0)):
                want = "a finite number > 0" if name == "learning_rate" else "a finite number >= 0"
                raise ValidationError(name, want, repr(v))
        for name in ("seed", "lora_rank", "num_workers", "warmup_steps", "checkpoint_every", "keep_checkpoints"):
            v = getattr(self, name, 0)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0
                                  or v >= (2**32 if name == "seed" else 2**63)):
                raise ValidationError(name, "an integer in [0, 2**32)" if name == "seed" else "an integer >= 0",
                                      repr(v))

    @staticmethod
    def preset_clip(preset: str) -> dict:
        """The clip fields a preset fixes unless a config or flag says otherwise: ``num_frames``,
        ``height``, ``width`` (the preset's true size: 49x480x832 for the Wan presets),
        ``frame_stride`` None (chosen from the dataset's fps) and ``target_fps`` (the preset's)."""
        from contactflow.model.configuration_contactflow import PRESETS

        p = PRESETS.get(preset)
        if p is None:
            return {}
        return {"num_frames": p.num_frames, "height": p.height, "width": p.width, "frame_stride": None,
                "target_fps": p.fps}

    def source_configs(self) -> list[ClipDataConfig]:
        """The clip configuration of every training source: ``data``, then each of
        ``extra_sources`` (``data``'s settings except its ``SOURCE_FIELDS``, overridden by the
        source's own fields)."""
        defaults = ClipDataConfig()
        own = {name: getattr(defaults, name) for name in SOURCE_FIELDS}
        return [self.data, *(dataclasses.replace(self.data, **{**own, **src}) for src in self.extra_sources)]

    def mix_weights(self) -> list[float]:
        """The sampling weight of each source, normalized (``mix``, or equal weights)."""
        w = [float(x) for x in (self.mix or [1.0] * (1 + len(self.extra_sources)))]
        total = sum(w)
        return [x / total for x in w]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict, source=None) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValidationError(unknown[0], f"one of the TrainConfig fields {sorted(names)}", "an unknown key",
                                  source)
        return cls(**d)

    @classmethod
    def load(cls, path_or_preset: str) -> TrainConfig:
        """A preset name (defaults for that preset) or a YAML / JSON file of this dataclass."""
        if path_or_preset in PRESETS:
            return cls(preset=path_or_preset, data={})
        path = Path(path_or_preset)
        if not path.is_file():
            raise ValidationError("CONFIG", f"a preset name {sorted(PRESETS)} or a YAML/JSON file",
                                  repr(path_or_preset))
        text = path.read_text()
        try:
            if path.suffix.lower() in (".yaml", ".yml"):
                d = require("yaml", "model", "YAML training configs").safe_load(text)
            else:
                d = json.loads(text)
        except Exception as exc:  # noqa: BLE001 - any parser error is a format problem of this file
            raise FileFormatError(path, f"cannot parse training config: {exc}") from exc
        if not isinstance(d, dict):
            raise FileFormatError(path, "a training config must be a mapping of TrainConfig fields")
        return cls.from_dict(d, source=path)
