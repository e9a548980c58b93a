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
from contactflow.core.errors import FileFormatError, MissingWeightsError, ValidationError
from contactflow.model import train_state as ckpt
from contactflow.model.configuration_contactflow import check_clip_size, get_preset
from contactflow.model.configuration_train import TrainConfig
from contactflow.model.dataset import ContactFlowClipDataset, check_latents_vae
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
        control = batch["control"] if c.use_control else torch.zeros_like(batch["control"])
        return model.training_loss(latents, cond, control, batch["agent_mask"], self.text(batch["prompt"]),
                                   control_dropout=c.control_dropout if c.use_control else 0.0,
                                   sigma_shift=c.sigma_shift, sigma_distribution=c.sigma_distribution,
                                   loss_reduce=c.loss_reduce)


def load_model(config: TrainConfig) -> ContactFlowWorldModel:
    """The starting model: random (tiny presets, no weights) or from ``config.weights``."""
    preset = get_preset(config.preset)
    if config.weights:
        return ContactFlowWorldModel.from_pretrained(config.weights, preset=preset)
    if preset.hf_repo is not None:
        raise MissingWeightsError(preset.hf_repo, preset.default_weights_dir(), f"https://huggingface.co/{preset.hf_repo}",
                                  hint="pass weights=<local Wan diffusers directory>")
    return ContactFlowWorldModel.from_preset(preset, seed=config.seed)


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


def train(config: TrainConfig, progress: bool = True) -> dict:
    """Run training; returns a summary (steps, final loss, seconds, output paths)."""
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs, set_seed

    torch.set_num_threads(max(1, int(config.num_threads)))
    preset = get_preset(config.preset)
    d = config.data
    check_clip_size(preset, d.num_frames, d.height, d.width, "data")
    accelerator = Accelerator(
        mixed_precision=config.mixed_precision, gradient_accumulation_steps=config.gradient_accumulation,
        kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=preset.two_experts)])
    set_seed(config.seed)
    model = load_model(config)
    if d.latents_dir is not None:
        check_latents_vae(d.latents_dir, model.vae)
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
    dataset = ContactFlowClipDataset(d)
    dataset.warm(progress=progress and accelerator.is_main_process)
    sampler = EpochSampler(len(dataset), config.seed)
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
        ckpt.remove_partial(out)
        atomic_write_json(out / "train_config.json", config.to_dict())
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
                bar.set_postfix(loss=f"{last_loss:.4f}")
                window, t_last = [], now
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
    accelerator.wait_for_everyone()
    return {"steps": step, "loss": last_loss, "seconds": time.time() - t_start, "output_dir": str(out),
            "final": str(final), "log": str(log_path), "stopped_early": stopped_early}


def _prune(out: Path, keep: int, accelerator) -> None:
    if not accelerator.is_main_process or keep <= 0:
        return
    for old in ckpt.checkpoints(out)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
