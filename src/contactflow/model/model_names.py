"""Model names: what ``load_world_model`` and every ``--model`` flag accept, resolved to a folder.

A name is, in this order:

1. a local folder (a ``contactflow train`` checkpoint with ``contactflow.json``, or a Wan diffusers
   folder together with a preset);
2. a committed demo model: any folder under ``contactflow/assets/models/`` that holds a
   ``contactflow.json`` (listed, never hard-coded: :func:`demo_model_names`);
3. a preset name (``tiny``: random weights; a real preset: its ``default_weights_dir()``);
4. a Hugging Face id ``owner/name``, looked up in the local Hugging Face cache only (no network);
   when absent, the error says how to download it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from contactflow.core.errors import MissingWeightsError, ValidationError
from contactflow.model.configuration_contactflow import PRESETS, ModelPreset, get_preset

DEMO_MODELS_DIR = Path(__file__).resolve().parent.parent / "assets" / "models"
MANIFEST = "contactflow.json"


@dataclass(frozen=True)
class ResolvedModel:
    """Where a model name points.

    Attributes:
        name: the name as given.
        kind: ``"folder"``, ``"demo"``, ``"preset"`` (random weights) or ``"huggingface"``.
        path: the folder to load (None for a random-weights preset).
        preset: the preset to load a plain Wan diffusers folder with (None for our checkpoints).
    """

    name: str
    kind: str
    path: Path | None
    preset: ModelPreset | None = None


def demo_model_names(models_dir: str | Path = DEMO_MODELS_DIR) -> list[str]:
    """Names of the committed demo models: the folders of ``models_dir`` holding a ``contactflow.json``."""
    root = Path(models_dir)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / MANIFEST).is_file())


def _huggingface_snapshot(repo_id: str) -> Path:
    try:
        from huggingface_hub import snapshot_download
        from huggingface_hub.errors import LocalEntryNotFoundError
    except ImportError as exc:  # huggingface_hub comes with diffusers ([model] extra)
        raise MissingWeightsError(repo_id, "the local Hugging Face cache", f"https://huggingface.co/{repo_id}",
                                  hint="install contactflow[model] and run `hf download " + repo_id + "`") from exc
    try:
        return Path(snapshot_download(repo_id, local_files_only=True))
    except (LocalEntryNotFoundError, FileNotFoundError, OSError, ValueError) as exc:
        raise MissingWeightsError(repo_id, "the local Hugging Face cache", f"https://huggingface.co/{repo_id}",
                                  hint=f"not downloaded; run `hf download {repo_id}` (or `huggingface-cli download "
                                       f"{repo_id}`) and try again") from exc


def resolve_model(name_or_path: str | Path, preset: str | ModelPreset | None = None,
                  models_dir: str | Path = DEMO_MODELS_DIR) -> ResolvedModel:
    """Resolve a ``--model`` value (see the module docstring for the order).

    Raises:
        ValidationError: the name is none of the accepted kinds (the message lists the demo names
            and presets).
        MissingWeightsError: a Hugging Face id not in the local cache (the message says how to
            download it), or a real preset whose weights are absent.
    """
    spec = str(name_or_path)
    given = get_preset(preset) if preset is not None else None
    path = Path(spec).expanduser()
    if path.is_dir():
        return ResolvedModel(spec, "folder", path, given)
    if spec in demo_model_names(models_dir):
        return ResolvedModel(spec, "demo", Path(models_dir) / spec)
    if spec in PRESETS:
        p = PRESETS[spec]
        if p.hf_repo is None:
            return ResolvedModel(spec, "preset", None, p)
        if p.default_weights_dir().is_dir():
            return ResolvedModel(spec, "folder", p.default_weights_dir(), p)
        return ResolvedModel(spec, "huggingface", _huggingface_snapshot(p.hf_repo), p)
    if spec.count("/") == 1 and not spec.startswith((".", "/", "~")):
        snapshot = _huggingface_snapshot(spec)
        if given is None and not (snapshot / MANIFEST).is_file():
            given = next((p for p in PRESETS.values() if p.hf_repo == spec), None)
            if given is None:
                raise ValidationError("preset", f"a preset for the Wan folder {spec} (one of {sorted(PRESETS)})",
                                      "none given and none has this hf_repo")
        return ResolvedModel(spec, "huggingface", snapshot, given)
    raise ValidationError("model", f"a model folder, a demo model ({', '.join(demo_model_names(models_dir))}), a "
                                   f"preset ({', '.join(sorted(PRESETS))}) or a Hugging Face id owner/name",
                          repr(spec))
