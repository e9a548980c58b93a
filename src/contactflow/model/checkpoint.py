"""A world-model checkpoint's records beside its weights: the control it was trained with, and
packaging a trained model into a small committable directory (the committed demo models)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch

from contactflow.core.errors import FileFormatError, ValidationError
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


def package_model(final_dir: str | Path, dest: str | Path, vae_from: str | Path | None = None,
                  files: tuple = (), half: bool = True) -> Path:
    """Copy a trained model into a small committable directory.

    Args:
        final_dir: ``contactflow train`` output ``final/``.
        dest: target directory (e.g. ``src/contactflow/assets/models/demo_contactflow``).
        vae_from: a checkpoint whose VAE replaces the model's (the decoder-only fine-tune: the
            encoder, hence the latents the model was trained on, is the same).
        files: extra files copied next to the model (training log, config, command).
        half: store transformer, branch and text encoder in float16 (loaded back as float32).
    """

    model = ContactFlowWorldModel.from_pretrained(final_dir)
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
    extra = {k: v for k, v in meta.items() if k not in ("format_version", "preset", "components")}
    extra["packaged"] = {"from": str(final_dir), "vae_from": None if vae_from is None else str(vae_from),
                         "stored_dtype": "float16" if half else "float32"}
    model.save_pretrained(dest, extra=extra)
    for f in files:
        shutil.copy(f, dest / Path(f).name)
    return dest
