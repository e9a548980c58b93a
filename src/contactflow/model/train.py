"""The training loop (accelerate): CPU, one GPU, multi-GPU / multi-node via ``accelerate launch``.

Frozen VAE and text encoder, frozen backbone unless ``trainable="all"``, optional LoRA; the
masked flow-matching loss of :meth:`ContactFlowWorldModel.training_loss`. Checkpoints are
step-based and hold only what changes (trainable parameters, optimizer, LR schedule, RNG states of
every process, data position), so resuming continues bit-exactly where the run stopped: the data
order is a seeded permutation per epoch and every random draw (noise, noise level, control
dropout) comes from the restored global RNG.
"""

from __future__ import annotations

import json
import logging
import math
import random
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file
from tqdm import tqdm

from contactflow.core.atomic import atomic_directory, atomic_write_json, commit_directory
from contactflow.core.errors import FileFormatError, MissingWeightsError, ValidationError, require
from contactflow.core.video import write_video
from contactflow.core.viz import side_by_side
from contactflow.model import train_state as ckpt
from contactflow.model.augment import hide_first_frame_object, jitter_footprint
from contactflow.model.checkpoint import strip_machine_paths, write_diffusers_index, write_model_card
from contactflow.model.configuration_contactflow import check_clip_size, get_preset
from contactflow.model.configuration_train import TrainConfig
from contactflow.model.dataset import ContactFlowClipDataset, MixedClipDataset, check_latents_vae
from contactflow.model.validation import filmstrip, validate, validation_dataset
from contactflow.model.world_model import ContactFlowWorldModel

logger = logging.getLogger(__name__)

LOG_NAME = "train_log.jsonl"


class EpochSampler(torch.utils.data.Sampler):
    """A seeded random permutation per epoch (``set_epoch``), the same on every process."""

    def __init__(self, length: int, seed: int):
        self.length = length
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.length

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 100003 + self.epoch)
        return iter(torch.randperm(self.length, generator=g).tolist())


class WeightedEpochSampler(torch.utils.data.Sampler):
    """Seeded draws over concatenated sources: each of the ``sum(lengths)`` items of an epoch comes from
    source ``s`` with probability ``weights[s]``, walking a per-epoch permutation of that source's
    items (cycled when drawn more often than it has items). The same on every process."""

    def __init__(self, lengths: list[int], weights: list[float], seed: int):
        self.lengths, self.weights, self.seed, self.epoch = list(lengths), list(weights), seed, 0
        self.offsets = [sum(self.lengths[:i]) for i in range(len(self.lengths))]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return sum(self.lengths)

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 100003 + self.epoch)
        perms = [torch.randperm(n, generator=g).tolist() for n in self.lengths]
        picks = torch.multinomial(torch.tensor(self.weights, dtype=torch.float64), len(self), replacement=True,
                                  generator=g).tolist()
        used = [0] * len(self.lengths)
        out = []
        for s in picks:
            out.append(self.offsets[s] + perms[s][used[s] % self.lengths[s]])
            used[s] += 1
        return iter(out)


def collate(items: list[dict]) -> dict:
    out = {}
    for key in items[0]:
        values = [it[key] for it in items]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else values
    return out


class TrainingModule(torch.nn.Module):
    """Holds the world model's networks so that accelerate/DDP wraps one module; forward = loss."""

    def __init__(self, model: ContactFlowWorldModel, config: TrainConfig):
        super().__init__()
        self.model = model
        self.config = config
        self.networks = torch.nn.ModuleDict({k: v for k, v in model.modules().items()
                                             if k in ("transformer", "transformer_2", "branch", "branch_2")})
        self._text_cache: dict[str, torch.Tensor] = {}

    def text(self, prompts: list[str]) -> torch.Tensor:
        missing = [p for p in dict.fromkeys(prompts) if p not in self._text_cache]
        if missing:
            for p, e in zip(missing, self.model.encode_prompt(missing)):
                self._text_cache[p] = e
        return torch.stack([self._text_cache[p] for p in prompts])

    def forward(self, batch: dict) -> dict:
        c = self.config
        model = self.model
        if "lat_latents" in batch:
            cond = {k[4:]: v for k, v in batch.items() if k.startswith("lat_")}
        else:
            cond = model.condition_latents(batch["video"])
        latents = cond.pop("latents")
        if "z0" not in cond:
            cond["z0"] = (cond["cond"] if "cond" in cond else latents)[:, :, :1]
        if model.preset.reference_frame:
            with torch.no_grad():
                cond["ref"] = model.encode_video(batch["reference"])
                if c.first_frame_object_dropout > 0:
                    first = hide_first_frame_object(batch["video"], batch["object_mask"], c.first_frame_object_dropout)
                    edited = (first != batch["video"][:, :, :1]).flatten(1).any(dim=1)
                    if bool(edited.any()):  # only the painted-out frames need the VAE again
                        cond["z0"] = cond["z0"].clone()
                        cond["z0"][edited] = model.encode_video(first[edited]).to(cond["z0"])
        control = batch["control"] if c.use_control else torch.zeros_like(batch["control"])
        if c.use_control and c.control_augment > 0:
            control = jitter_footprint(control, c.control_augment)
        return model.training_loss(latents, cond, control, batch["agent_mask"], self.text(batch["prompt"]),
                                   control_dropout=c.control_dropout if c.use_control else 0.0,
                                   sigma_shift=c.sigma_shift, sigma_distribution=c.sigma_distribution,
                                   loss_reduce=c.loss_reduce, object_mask=batch.get("object_mask"),
                                   object_weight=c.object_weight)


def load_model(config: TrainConfig) -> ContactFlowWorldModel:
    """The starting model: random (tiny presets, no weights) or from ``config.weights``."""
    preset = get_preset(config.preset)
    if config.weights:
        model = ContactFlowWorldModel.from_pretrained(config.weights, preset=preset)
        if model.preset.reference_frame and not config.reference_frame:
            raise ValidationError("reference_frame", "true: the checkpoint was trained with a reference frame",
                                  "false", config.weights)
    elif preset.hf_repo is not None:
        raise MissingWeightsError(preset.hf_repo, preset.default_weights_dir(), f"https://huggingface.co/{preset.hf_repo}",
                                  hint="pass weights=<local Wan diffusers directory>")
    else:
        model = ContactFlowWorldModel.from_preset(preset, seed=config.seed)
    if config.reference_frame:  # no weights change: switched on for a fresh model and a loaded one alike
        model.preset = model.preset.replace(reference_frame=True)
    check_object_dropout(config, model.preset)
    return model


def check_object_dropout(config: TrainConfig, preset) -> None:
    """``first_frame_object_dropout`` edits the first frame's latent only where that latent is just
    the condition (a residual-latent model's targets are relative to it)."""
    if config.first_frame_object_dropout > 0 and preset.residual_latents:
        raise ValidationError("first_frame_object_dropout", "0 for a residual-latent preset (its targets are "
                              "relative to the first frame's latent)", repr(config.first_frame_object_dropout))


def trainable_parameters(model: ContactFlowWorldModel, config: TrainConfig) -> dict[str, torch.nn.Parameter]:
    """Mark and return the trained parameters (name -> parameter, names as in TrainingModule.networks)."""
    model.freeze()
    names = ["branch", "branch_2"] + (["transformer", "transformer_2"] if config.trainable == "all" else [])
    params = {}
    for name, module in model.modules().items():
        if name not in ("transformer", "transformer_2", "branch", "branch_2"):
            continue
        for pname, p in module.named_parameters():
            train = name in names or (config.lora_rank > 0 and "lora_" in pname)
            if train:
                p.requires_grad_(True)
                params[f"{name}.{pname}"] = p
        if name in names or config.lora_rank > 0:
            module.train()
    return params


def _rng_state() -> dict:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: Path, accelerator, params: dict, optimizer, lr_scheduler, step: int, config: TrainConfig):
    """Write a resumable checkpoint (see ``contactflow.model.checkpoint``): trainable params,
    optimizer, LR schedule, RNG (per process), step; into a temporary folder renamed when complete."""
    tmp = path.with_name(path.name + ckpt.PARTIAL_SUFFIX)
    if accelerator.is_main_process:
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
    accelerator.wait_for_everyone()
    try:
        ckpt.save_state(tmp, f"rng_{accelerator.process_index}", _rng_state())
        accelerator.wait_for_everyone()
        if accelerator.is_main_process:
            save_file({k: v.detach().cpu().contiguous() for k, v in params.items()},
                      str(tmp / "trainable.safetensors"))
            ckpt.save_state(tmp, "optimizer", optimizer.state_dict())
            ckpt.save_state(tmp, "scheduler", lr_scheduler.state_dict())
            ckpt.write_state(tmp, step, config.to_dict())
            commit_directory(tmp, path, overwrite=True)
    except BaseException:  # an error, Ctrl-C or SIGTERM mid-save: no partial folder is left
        if accelerator.is_main_process:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    accelerator.wait_for_everyone()


def _legacy_state(path: Path, name: str):
    """A pre-safetensors ``<name>.pt`` file, read with ``weights_only=True`` (never unpickles code)."""
    f = path / f"{name}.pt"
    try:
        return torch.load(f, weights_only=True, map_location="cpu")
    except FileNotFoundError as exc:
        raise FileFormatError(f, "missing from the checkpoint") from exc
    except Exception as exc:  # noqa: BLE001 - a refused or damaged pickle
        raise FileFormatError(f, "cannot be read safely (an old or crafted pickle, or truncated; only plain tensors "
                                 f"and containers are accepted): {' '.join(str(exc).split())[:160]}") from exc


def load_checkpoint(path: Path, accelerator, params: dict, optimizer, lr_scheduler) -> int:
    """Restore a checkpoint written by :func:`save_checkpoint`; returns its step. Nothing is
    unpickled; a damaged, truncated or foreign checkpoint raises FileFormatError."""
    state = ckpt.verify_checkpoint(path)
    saved = ckpt.load_tensors(path / "trainable.safetensors")
    if set(saved) != set(params):
        extra, missing = sorted(set(saved) - set(params)), sorted(set(params) - set(saved))
        raise FileFormatError(path, f"trainable parameters differ from this run (unexpected {extra[:3]}, "
                                    f"missing {missing[:3]}): a checkpoint for another preset or setting?")
    with torch.no_grad():
        for k, p in params.items():
            if saved[k].shape != p.shape:
                raise FileFormatError(path, f"parameter {k} has shape {tuple(saved[k].shape)}, expected "
                                            f"{tuple(p.shape)} (another preset?)")
            p.copy_(saved[k].to(p))
    legacy = not (path / "optimizer.json").is_file()
    opt = _legacy_state(path, "optimizer") if legacy else ckpt.load_state(path, "optimizer")
    sched = _legacy_state(path, "scheduler") if legacy else ckpt.load_state(path, "scheduler")
    try:
        optimizer.load_state_dict(opt)
        lr_scheduler.load_state_dict(sched)
    except (KeyError, ValueError, TypeError, IndexError, RuntimeError) as exc:
        raise FileFormatError(path, f"optimizer or scheduler state does not fit this run ({type(exc).__name__}: "
                                    f"{' '.join(str(exc).split())[:160]})") from exc
    name = f"rng_{accelerator.process_index}"
    if (path / f"{name}.json").is_file():
        _set_rng_state(ckpt.load_state(path, name))
    elif (path / f"{name}.pt").is_file():
        _set_rng_state(_legacy_state(path, name))
    return int(state["step"])


def lr_factor(config: TrainConfig):
    """The learning-rate multiplier per optimizer step: linear warm-up, then constant or cosine."""
    warmup = max(0, int(config.warmup_steps))
    total = int(config.max_steps)

    def factor(s: int) -> float:
        if s < warmup:
            return (s + 1) / (warmup + 1)
        if config.lr_schedule == "constant" or total <= warmup:
            return 1.0
        progress = min(1.0, (s - warmup) / (total - warmup))
        return config.min_lr_ratio + (1.0 - config.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))

    return factor


def find_resume(config: TrainConfig) -> Path | None:
    """The checkpoint to resume from: ``resume="latest"`` = the newest *complete* checkpoint of
    ``output_dir`` (newer incomplete ones are reported on stderr and passed over; none = start
    anew); a path must be a complete checkpoint."""
    if config.resume is None:
        return None
    if config.resume == "latest":
        found, passed = ckpt.find_complete(Path(config.output_dir))
        for why in passed:
            logger.warning("--resume latest: skipping incomplete %s", why)
        if passed:
            logger.warning("resuming from %s", found.name if found else "scratch (no complete checkpoint)")
        return found
    path = Path(config.resume)
    ckpt.verify_checkpoint(path)
    return path


def clip_summary(dataset, preset_name: str) -> list[str]:
    """Lines saying what training cuts: clip size, frame stride and rates, windows, sources and weights."""
    c, fps = dataset.config, dataset.source_fps
    rate = f"{fps:g} fps -> {fps / c.frame_stride:g} fps" if fps else "fps unknown"
    lines = [f"train: preset {preset_name}, clips {c.num_frames}x{c.height}x{c.width}, frame stride {c.frame_stride} "
             f"({rate}), {len(dataset)} windows from {len(dataset.episode_ids)} episodes of {c.source}"]
    for src, w in zip(getattr(dataset, "sources", []), getattr(dataset, "weights", [])):
        sc = src.config
        flows = f"flows from {sc.flow_dir}" if sc.flow_dir else f"ground truth '{sc.ground_truth_key}'"
        lines.append(f"train: source {sc.source}: weight {w:.3f}, {len(src)} windows from {len(src.episode_ids)} "
                     f"episodes, {flows}")
    return lines


def mask_summary(dataset) -> list[str]:
    """Where each source's agent masks came from, over the windows prepared so far (after ``warm``)."""
    lines = []
    for src in getattr(dataset, "sources", [dataset]):
        counts = getattr(src, "mask_sources", {})
        if counts:
            said = ", ".join(f"{k} ({n} windows)" for k, n in sorted(counts.items()))
            lines.append(f"train: agent masks of {src.config.source}: {said}")
    return lines


def check_mixed_latents(config: TrainConfig) -> None:
    """Mixed sources train either all on precomputed latents (each source its own ``latents_dir``:
    one batch draws from several sources) or all on video; raise naming the sources that differ."""
    sources = config.source_configs()
    with_latents = [s.latents_dir is not None for s in sources]
    if any(with_latents) and not all(with_latents):
        names = ["data" if i == 0 else f"extra_sources[{i - 1}]" for i in range(len(sources))]
        missing = [f"{n} ({s.source})" for n, s, has in zip(names, sources, with_latents) if not has]
        raise ValidationError("latents_dir", "precomputed latents for every mixed source or for none "
                                             "(--precompute-latents DIR writes one folder per source)",
                              f"none for {', '.join(missing)}")
    dirs = [str(Path(s.latents_dir).resolve()) for s in sources if s.latents_dir is not None]
    if len(set(dirs)) != len(dirs):
        raise ValidationError("latents_dir", "one folder per mixed source", f"a folder shared by two sources: {dirs}")


def train(config: TrainConfig, progress: bool = True, on_start=None) -> dict:
    """Run training; returns a summary (steps, final loss, seconds, output paths).

    ``on_start``: called with each line of ``clip_summary`` before the first step (the command
    prints them; they are also logged at info)."""
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs, set_seed

    torch.set_num_threads(max(1, int(config.num_threads)))
    preset = get_preset(config.preset)
    d = config.data
    check_clip_size(preset, d.num_frames, d.height, d.width, "data")
    if config.log_with != "none":  # accelerate drops a tracker whose package is missing: refuse instead
        require(config.log_with, "model" if config.log_with == "tensorboard" else "wandb",
                f"training logs (log_with={config.log_with!r}; 'none' writes only {LOG_NAME})")
    accelerator = Accelerator(
        mixed_precision=config.mixed_precision, gradient_accumulation_steps=config.gradient_accumulation,
        log_with=None if config.log_with == "none" else config.log_with, project_dir=config.output_dir,
        kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=preset.two_experts)])
    set_seed(config.seed)
    dataset = ContactFlowClipDataset(d)
    held_out = validation_dataset(config)
    if held_out is not None:
        overlap = sorted(set(held_out[0].episode_ids) & set(dataset.episode_ids))
        if overlap:
            raise ValidationError("validation_episodes", "episodes not trained on (set data.episodes to the training "
                                                         "episodes)", f"{overlap} are in the training data")
    if config.extra_sources:
        check_mixed_latents(config)
        extra = [ContactFlowClipDataset(c) for c in config.source_configs()[1:]]
        dataset = MixedClipDataset([dataset, *extra], config.mix_weights())
    for source in getattr(dataset, "sources", [dataset]):
        source.window(0)  # a source without flows or agent masks fails here, before the model loads
    model = load_model(config)
    for source in config.source_configs():
        if source.latents_dir is not None:
            check_latents_vae(source.latents_dir, model.vae)
    if config.lora_rank > 0:
        model.add_lora(config.lora_rank, config.lora_alpha)
    model.to(accelerator.device)
    if config.mixed_precision != "no" and config.trainable == "branch" and config.lora_rank == 0:
        # the frozen backbone only needs to run in the compute precision (halves its memory)
        half = torch.bfloat16 if config.mixed_precision == "bf16" else torch.float16
        for frozen in (model.transformer, model.transformer_2):
            if frozen is not None:
                frozen.to(half)
    params = trainable_parameters(model, config)
    if not params:
        raise ValidationError("trainable", "at least one trainable parameter", "none")
    if config.gradient_checkpointing:
        for name in ("transformer", "transformer_2", "branch", "branch_2"):
            module = getattr(model, name)
            if module is not None:
                module.enable_gradient_checkpointing()
    if accelerator.is_main_process:
        for line in clip_summary(dataset, preset.name):
            logger.info(line)
            if on_start is not None:
                on_start(line)
    dataset.warm(progress=progress and accelerator.is_main_process)
    if accelerator.is_main_process:
        for line in mask_summary(dataset):
            logger.info(line)
            if on_start is not None:
                on_start(line)
    sampler = (WeightedEpochSampler([len(x) for x in dataset.sources], dataset.weights, config.seed)
               if isinstance(dataset, MixedClipDataset) else EpochSampler(len(dataset), config.seed))
    loader = torch.utils.data.DataLoader(dataset, batch_size=config.batch_size, sampler=sampler, collate_fn=collate,
                                         num_workers=config.num_workers, drop_last=len(dataset) >= config.batch_size,
                                         # own generator: creating an iterator must not draw from the global
                                         # RNG that noise and dropout use (exact resume)
                                         generator=torch.Generator().manual_seed(config.seed))
    module = TrainingModule(model, config)
    optimizer = torch.optim.AdamW(list(params.values()), lr=config.learning_rate, weight_decay=config.weight_decay)
    lr_scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lr_factor(config))
    module, optimizer, loader, lr_scheduler = accelerator.prepare(module, optimizer, loader, lr_scheduler)
    out = Path(config.output_dir)
    step = 0
    resume = find_resume(config)
    if resume is not None:
        step = load_checkpoint(resume, accelerator, params, optimizer, lr_scheduler)
        logger.info("resumed from %s at step %d", resume, step)
    if accelerator.is_main_process:
        out.mkdir(parents=True, exist_ok=True)
        ckpt.remove_partial(out)
        atomic_write_json(out / "train_config.json", config.to_dict())
    if config.log_with != "none":
        accelerator.init_trackers(config.log_with, config=_scalar_config(config))
    batches_per_epoch = len(loader)
    micro = step * config.gradient_accumulation
    epoch, skip = divmod(micro, batches_per_epoch)
    log_path = out / LOG_NAME
    bar = tqdm(total=config.max_steps, initial=step, desc="train",
               disable=not (progress and accelerator.is_main_process))
    t_start = time.time()
    t_last, window = time.time(), []
    last_loss = math.nan
    stopped_early = False
    while step < config.max_steps and not stopped_early:
        batches = accelerator.skip_first_batches(loader, skip) if skip else loader
        skip = 0
        # accelerate's loaders set the sampler's epoch from their own counter: set both
        for obj in (batches, loader, sampler):
            if hasattr(obj, "set_epoch"):
                obj.set_epoch(epoch)
        for batch in batches:
            with accelerator.accumulate(module):
                result = module(batch)
                loss = result["loss"]
                if not torch.isfinite(loss):
                    raise ValidationError("loss", "a finite loss", f"{loss.item()} at step {step}")
                accelerator.backward(loss)
                if accelerator.sync_gradients and config.max_grad_norm > 0:
                    accelerator.clip_grad_norm_(list(params.values()), config.max_grad_norm)
                optimizer.step()
                lr_scheduler.step()
                optimizer.zero_grad(set_to_none=True)
            if not accelerator.sync_gradients:
                continue
            step += 1
            window.append(accelerator.gather(loss.detach()[None]).mean().item())
            bar.update(1)
            if step % config.log_every == 0 or step == config.max_steps:
                last_loss = float(np.mean(window))
                now = time.time()
                line = {"step": step, "loss": last_loss, "lr": lr_scheduler.get_last_lr()[0],
                        "sec_per_step": (now - t_last) / len(window), "elapsed_s": now - t_start}
                if accelerator.is_main_process:
                    with log_path.open("a") as f:
                        f.write(json.dumps(line) + "\n")
                accelerator.log({"train/loss": last_loss, "train/lr": line["lr"],
                                 "train/sec_per_step": line["sec_per_step"]}, step=step)
                bar.set_postfix(loss=f"{last_loss:.4f}")
                window, t_last = [], now
            if held_out is not None and step % config.validate_every == 0 and accelerator.is_main_process:
                _validation_pass(model, held_out, config, step, out, accelerator, log_path)
            over_time = config.time_limit_s > 0 and time.time() - t_start > config.time_limit_s
            if config.checkpoint_every and step % config.checkpoint_every == 0 or over_time or step == config.max_steps:
                save_checkpoint(out / f"checkpoint-{step}", accelerator, params, optimizer, lr_scheduler, step, config)
                logger.info("step %d: checkpoint %s", step, out / f"checkpoint-{step}")
                _prune(out, config.keep_checkpoints, accelerator)
            if over_time:
                logger.warning("time limit %.0f s reached: stopping at step %d of %d", config.time_limit_s, step,
                               config.max_steps)
                stopped_early = True
            if step >= config.max_steps or stopped_early:
                break
        epoch += 1
    bar.close()
    final = out / "final"
    if accelerator.is_main_process:
        include_backbone = config.trainable == "all" or preset.hf_repo is None
        with atomic_directory(final, overwrite=True) as tmp:  # a crash never leaves a half-written final/
            model.save_pretrained(tmp, include_backbone=include_backbone and config.lora_rank == 0,
                                  extra={"train": {"steps": step, "config": config.to_dict()}})
            dataset.checkpoint_processor().save_pretrained(tmp)  # the processor travels with the weights
            _finish_final(tmp, model, config, dataset, step, last_loss, log_path, name=final.name)
    accelerator.wait_for_everyone()
    accelerator.end_training()
    return {"steps": step, "loss": last_loss, "seconds": time.time() - t_start, "output_dir": str(out),
            "final": str(final), "log": str(log_path), "stopped_early": stopped_early}


def _finish_final(final: Path, model, config: TrainConfig, dataset, step: int, loss: float, log_path: Path,
                  name: str | None = None) -> None:
    """The diffusers layout (full checkpoints), no machine paths, the recipe and a model card
    (``name``: the folder's final name; ``final`` may be its temporary sibling)."""
    (final / "train_config.json").write_text(json.dumps(config.to_dict(), indent=2))
    if (final / "transformer").is_dir():
        write_diffusers_index(final, model)
    strip_machine_paths(final)
    val = [json.loads(x) for x in log_path.read_text().splitlines() if "val_psnr_masked" in x] \
        if log_path.is_file() else []
    results = f"Final training loss {loss:.4f} after {step} steps (masked flow-matching loss, last log window)."
    if val:
        v = val[-1]
        results += (f" Validation at step {v['step']} ({int(v['val_clips'])} held-out windows of "
                    f"{', '.join(map(str, config.validation_episodes))}, {config.validation_steps} sampler steps): "
                    f"agent-masked PSNR {v['val_psnr_masked']:.2f} dB, SSIM {v['val_ssim_masked']:.3f}.")
    d = config.data
    write_model_card(
        final, model, name=name, title=f"{Path(config.output_dir).name}: contactflow world model ({config.preset})",
        intended_use="Research: imagining short robot/human manipulation clips from a first frame and a "
                     "contact flow, on scenes like the training data. Not for deployment or for scenes, cameras "
                     "or embodiments unlike those below (the processor warns when inputs differ).",
        training_data=f"`{Path(d.source).name}`: {len(dataset.episode_ids)} episodes, {len(dataset)} windows of "
                      f"{d.num_frames} frames (stride {d.frame_stride}) at {d.width}x{d.height}; control: "
                      f"{d.control_source}{' from ' + Path(d.flow_dir).name if d.flow_dir else ' (ground truth)'}.",
        recipe="`contactflow train train_config.json` (the exact TrainConfig is next to this card; paths are "
               "reduced to their last component).",
        results=results,
        limits="The training loss and the validation rollouts (few steps, few clips, seed 0) are progress "
               "signals, not the benchmark: score the model with `contactflow benchmark` on held-out data, "
               "next to the copy-the-first-frame baseline.")


def _scalar_config(config: TrainConfig) -> dict:
    """The config flattened to scalars (``data.height`` ...), as trackers' hyper-parameter tables need."""
    flat = {}
    for key, value in config.to_dict().items():
        items = value.items() if isinstance(value, dict) else [(None, value)]
        for sub, v in items:
            name = key if sub is None else f"{key}.{sub}"
            flat[name] = v if isinstance(v, (int, float, str, bool)) else json.dumps(v)
    return flat


def _validation_pass(model, held_out, config: TrainConfig, step: int, out: Path, accelerator, log_path: Path) -> None:
    """Imagine the held-out windows; log the agent-masked scores and the clips (mp4 + tracker image)."""
    data, indices = held_out
    was_training = {name: m.training for name, m in model.modules().items()}
    for m in model.modules().values():
        m.eval()
    try:
        result = validate(model, data, indices, config.validation_steps)
    finally:
        for name, m in model.modules().items():
            m.train(was_training[name])
    accelerator.log(result.scalars(), step=step)
    with log_path.open("a") as f:
        f.write(json.dumps({"step": step, **{k.replace("/", "_"): v for k, v in result.scalars().items()}}) + "\n")
    folder = out / "validation"
    folder.mkdir(exist_ok=True)
    for k, (real, imagined) in enumerate(result.clips.values()):
        write_video(folder / f"step{step:07d}_clip{k}.mp4", side_by_side(real, imagined, labels=["real", "imagined"]),
                    data.processor.config.fps)
        if config.log_with == "tensorboard":
            writer = accelerator.get_tracker("tensorboard", unwrap=True)
            writer.add_image(f"val/clip{k}", filmstrip(real, imagined), step, dataformats="HWC")


def _prune(out: Path, keep: int, accelerator) -> None:
    if not accelerator.is_main_process or keep <= 0:
        return
    for old in ckpt.checkpoints(out)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
