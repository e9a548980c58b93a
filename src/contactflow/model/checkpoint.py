"""A world-model checkpoint's records beside its weights: the control it was trained with, and
packaging a trained model into a small committable directory (the committed demo models)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.model.dataset import vae_fingerprint
from contactflow.model.world_model import MANIFEST, ContactFlowWorldModel


def checkpoint_control_source(path: Path) -> str:
    """The control a checkpoint was trained with.

    Read from the ``train_config.json`` next to a packaged model, else from the training record
    that ``contactflow train`` stores in a ``final/`` directory's ``contactflow.json``; a model
    saved without a training record (``from_preset``, a fresh branch) has the contact-flow branch.

    Raises:
        FileFormatError: ``path`` is not a checkpoint folder (neither file is there).
    """
    cfg = Path(path) / "train_config.json"
    meta = Path(path) / MANIFEST
    if cfg.is_file():
        data = json.loads(cfg.read_text()).get("data", {})
    elif meta.is_file():
        data = json.loads(meta.read_text()).get("train", {}).get("config", {}).get("data", {})
    else:
        raise FileFormatError(path, f"not a contactflow checkpoint (no train_config.json or {MANIFEST})")
    return data.get("control_source", "contact_flow")


AVERAGED_NETWORKS = ("transformer", "branch", "transformer_2", "branch_2")


def average_weights(model: ContactFlowWorldModel, path: str | Path, others: tuple) -> None:
    """Replace ``model``'s networks by the uniform mean of its own weights and those of ``others``.

    The averaging of checkpoints of one training lineage (the ends of successive cosine cycles, as
    in stochastic weight averaging): backbone and branch (and a second expert's) are averaged in
    float32; the codec, text encoder and scheduler stay ``model``'s. ``path`` names ``model`` in
    errors.

    Raises:
        ValidationError: another checkpoint has another preset, control, codec (VAE weights) or
            network layout (parameter names or shapes).
    """
    control, codec = checkpoint_control_source(Path(path)), vae_fingerprint(model.vae)
    sums = {name: {k: v.detach().float().clone() for k, v in getattr(model, name).state_dict().items()}
            for name in AVERAGED_NETWORKS if getattr(model, name) is not None}
    layouts = {name: {k: tuple(v.shape) for k, v in acc.items()} for name, acc in sums.items()}
    for other_path in others:
        other = ContactFlowWorldModel.from_pretrained(other_path)
        checks = [("preset", model.preset.name, other.preset.name),
                  ("control", control, checkpoint_control_source(Path(other_path))),
                  ("codec (VAE weights)", codec, vae_fingerprint(other.vae))]
        for what, mine, theirs in checks:
            if mine != theirs:
                raise ValidationError(f"average {other_path}", f"the {what} of {path}: {mine}", theirs)
        for name, acc in sums.items():
            state = getattr(other, name).state_dict()
            if {k: tuple(v.shape) for k, v in state.items()} != layouts[name]:
                raise ValidationError(f"average {other_path}", f"the {name} layout of {path}",
                                      "other parameter names or shapes")
            for k, v in state.items():
                acc[k] += v.float()
    n = 1 + len(others)
    for name, acc in sums.items():  # load_state_dict copies into the networks' own dtypes
        getattr(model, name).load_state_dict({k: v / n for k, v in acc.items()})


def package_model(final_dir: str | Path, dest: str | Path, vae_from: str | Path | None = None,
                  files: tuple = (), half: bool = True, sampling: dict | None = None,
                  average: tuple = ()) -> Path:
    """Copy a trained model into a small committable directory.

    Args:
        final_dir: ``contactflow train`` output ``final/``.
        dest: target directory (e.g. ``src/contactflow/assets/models/demo_contactflow``).
        vae_from: a checkpoint whose VAE replaces the model's (the decoder-only fine-tune: the
            encoder, hence the latents the model was trained on, is the same).
        files: extra files copied next to the model (training log, config, command).
        half: store transformer, branch and text encoder in float16 (loaded back as float32).
        sampling: the manifest's ``sampling`` (``{"steps": N}``: the model's default sampler
            steps, ``ContactFlowWorldModel.default_steps``); None keeps the trained model's.
        average: checkpoints of the same lineage whose networks are averaged with ``final_dir``'s
            (:func:`average_weights`); the manifest records them.
    """

    model = ContactFlowWorldModel.from_pretrained(final_dir)
    if average:
        average_weights(model, final_dir, average)
    if vae_from is not None:
        vae = ContactFlowWorldModel.from_pretrained(vae_from).vae
        enc_a, enc_b = model.vae.encoder.state_dict(), vae.encoder.state_dict()
        if not all(torch.equal(enc_a[k], enc_b[k]) for k in enc_a):
            raise ValidationError("vae_from", "a VAE with the same encoder (decoder-only fine-tune)",
                                  f"{vae_from} has another encoder")
        model.vae = vae
    if half:
        for name in ("transformer", "branch", "text_encoder"):
            getattr(model, name).to(torch.float16)
    dest = Path(dest)
    if dest.exists():
        shutil.rmtree(dest)
    meta = json.loads((Path(final_dir) / "contactflow.json").read_text())
    extra = {k: v for k, v in meta.items() if k not in ("format_version", "preset", "components", "sampling")}
    extra["packaged"] = {"from": str(final_dir), "vae_from": None if vae_from is None else str(vae_from),
                         "stored_dtype": "float16" if half else "float32"}
    if average:
        # the folders' last two components (e.g. cf6/final): no machine paths in a committed manifest
        extra["packaged"]["averaged_with"] = ["/".join(Path(a).resolve().parts[-2:]) for a in average]
    if sampling is not None:
        model.sampling = dict(sampling)
    model.save_pretrained(dest, extra=extra)
    for f in files:
        shutil.copy(f, dest / Path(f).name)
    for name in ("processor_config.json",):
        if (Path(final_dir) / name).is_file():
            shutil.copy(Path(final_dir) / name, dest / name)
    write_diffusers_index(dest, model)
    strip_machine_paths(dest)
    return dest


# --- the diffusers layout ------------------------------------------------------------------------

PIPELINE_CLASS = {"ti2v": "WanPipeline", "i2v": "WanImageToVideoPipeline", "vace": "WanVACEPipeline"}
PATH_FIELDS = ("source", "flow_dir", "latents_dir", "weights", "output_dir", "resume", "from", "vae_from")


def write_diffusers_index(path: str | Path, model: ContactFlowWorldModel) -> Path:
    """Make a full checkpoint open with a stock ``diffusers.DiffusionPipeline.from_pretrained``.

    Writes ``tokenizer/`` (when missing) and ``model_index.json`` naming the stock Wan pipeline of
    the preset's conditioning (``WanPipeline`` for TI2V, ``WanImageToVideoPipeline``,
    ``WanVACEPipeline``) and its components: ``transformer`` (``WanTransformer3DModel`` /
    ``WanVACETransformer3DModel``), ``vae``, ``text_encoder``, ``tokenizer``, ``scheduler``. The
    contact-flow branch (``branch/``) is ours: a stock pipeline ignores it (it samples the frozen
    backbone without control); ``ContactFlowWorldModel.from_pretrained`` / ``load_world_model``
    load everything.
    """
    import diffusers

    path = Path(path)
    preset = model.preset
    if not (path / "transformer").is_dir():
        raise ValidationError("checkpoint", "a full checkpoint (include_backbone=True) for a diffusers layout",
                              f"{path} holds only the branch")
    if not (path / "tokenizer").is_dir() and model.tokenizer is not None:
        model.tokenizer.save_pretrained(path / "tokenizer")
    transformer = "WanVACETransformer3DModel" if preset.variant == "vace" else "WanTransformer3DModel"
    index = {
        "_class_name": PIPELINE_CLASS[preset.conditioning],
        "_diffusers_version": diffusers.__version__,
        "scheduler": ["diffusers", type(model.scheduler).__name__],
        "text_encoder": ["transformers", type(model.text_encoder).__name__],
        "tokenizer": ["transformers", type(model.tokenizer).__name__],
        "transformer": ["diffusers", transformer],
        "transformer_2": ["diffusers", transformer] if model.transformer_2 is not None else [None, None],
        "vae": ["diffusers", type(model.vae).__name__],
        "boundary_ratio": preset.boundary_ratio,
    }
    if preset.conditioning == "i2v":
        index.update(image_encoder=[None, None], image_processor=[None, None])
    if preset.conditioning != "vace":
        index["expand_timesteps"] = preset.conditioning == "ti2v"
    out = path / "model_index.json"
    out.write_text(json.dumps(index, indent=2) + "\n")
    return out


def strip_machine_paths(path: str | Path) -> list[Path]:
    """Remove the paths of the machine that wrote a checkpoint: ``_name_or_path`` in every component
    config, and absolute paths in ``contactflow.json`` / ``train_config.json`` (replaced by their
    last component, e.g. ``/work/demo/sim_train`` -> ``sim_train``). Returns the files changed."""

    def clean(value, key=None):
        if isinstance(value, dict):
            return {k: clean(v, k) for k, v in value.items() if k != "_name_or_path"}
        if isinstance(value, list):
            return [clean(v) for v in value]
        if isinstance(value, str) and key in PATH_FIELDS and Path(value).is_absolute():
            return Path(value).name
        return value

    path = Path(path)
    changed = []
    for f in sorted([*path.glob("*/config.json"), *path.glob("*/scheduler_config.json"), path / "contactflow.json",
                     path / "train_config.json"]):
        if not f.is_file():
            continue
        before = json.loads(f.read_text())
        after = clean(before)
        if after != before:
            f.write_text(json.dumps(after, indent=2) + "\n")
            changed.append(f)
    return changed


def write_model_card(path: str | Path, model: ContactFlowWorldModel, *, title: str, intended_use: str,
                     training_data: str, recipe: str, results: str, limits: str, name: str | None = None) -> Path:
    """``README.md``: what the model is for, what it was trained on, how, what was measured and its limits.
    ``name``: what the load example calls the model (default: the folder's name)."""
    preset = model.preset
    counts = model.parameter_counts()
    text = f"""# {title}

Contact-flow-conditioned world model (`contactflow`), preset `{preset.name}` ({preset.variant} branch,
{preset.conditioning} conditioning, {preset.num_frames} frames of {preset.width}x{preset.height} at
{preset.fps:g} FPS); {counts.backbone:,} backbone + {counts.branch:,} branch parameters.

## Intended use

{intended_use.strip()}

## Load

```python
import contactflow
wm = contactflow.load_world_model("{name or Path(path).name}")   # or the folder's path
video = wm.imagine(first_frame, flow, camera)            # (T, H, W, 3) uint8
```

A stock `diffusers.DiffusionPipeline.from_pretrained(folder)` opens the backbone, VAE, text encoder
and scheduler (`model_index.json`); the contact-flow branch (`branch/`) needs `contactflow`.
`processor_config.json` is how inputs are resized, cropped and normalized (the same as in training).

## Training data

{training_data.strip()}

## Recipe

{recipe.strip()}

## Results

{results.strip()}

## Limits

{limits.strip()}
"""
    out = Path(path) / "README.md"
    out.write_text(text)
    return out
