"""Settings of the end-to-end demo."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from contactflow.core.errors import ValidationError
from contactflow.model.configuration_contactflow import DECODE_MODES

HELDOUT_SEED_BASE = 1_000_000
"""Held-out scene seeds start here; the demo models were trained on seeds below 10,000."""


@dataclass
class DemoConfig:
    """What `contactflow demo` runs.

    Attributes:
        out: output folder (data/, extraction/, report/index.html, report.json).
        quick: the small version (fewer episodes, fewer sampling steps) that finishes in minutes.
        seed: base seed; held-out scenes use seeds ``HELDOUT_SEED_BASE + 1000 * seed + i``.
        episodes_per_embodiment: held-out episodes simulated per embodiment (default 2 quick, 10 full).
        embodiments: embodiments simulated; the first is the one the demo models were trained on.
        extraction_size: (width, height) of the episodes contact flow is extracted from (the
            world model runs at its own, smaller resolution on the same scenes).
        imagine_steps: sampling steps of the world models (default None: each model's own,
            ``ContactFlowWorldModel.default_steps``, from its manifest).
        videos: clips per embodiment shown as side-by-side videos in the report.
        progress: show progress bars.
        models_dir: folder holding the demo checkpoints (default: the committed ones in
            ``contactflow/assets/models``).
        model_names: report label -> checkpoint folder name inside ``models_dir``.
        decodes: how imagined latents become frames, each scored as its own row
            (``ContactFlowWorldModel.DECODE_MODES``; sampling is shared, only decoding repeats).
    """

    out: Path = Path("runs/demo")
    quick: bool = False
    seed: int = 0
    episodes_per_embodiment: int | None = None
    embodiments: tuple[str, ...] = ("panda", "kuka_wsg50")
    extraction_size: tuple[int, int] = (160, 160)
    imagine_steps: int | None = None
    videos: int = 2
    progress: bool = True
    models_dir: Path | None = None
    model_names: dict = field(default_factory=lambda: {"contact flow": "demo_contactflow",
                                                        "robot silhouette": "demo_silhouette",
                                                        "first frame only": "demo_no_control"})
    decodes: tuple[str, ...] = ("direct", "first_frame_composite")

    def __post_init__(self):
        self.out = Path(self.out)
        if self.episodes_per_embodiment is None:
            self.episodes_per_embodiment = 2 if self.quick else 10
        if self.episodes_per_embodiment < 1:
            raise ValidationError("episodes_per_embodiment", "at least 1", repr(self.episodes_per_embodiment))
        if not self.decodes or any(d not in DECODE_MODES for d in self.decodes):
            raise ValidationError("decodes", f"one or more of {DECODE_MODES}", repr(self.decodes))
        if not self.embodiments:
            raise ValidationError("embodiments", "at least one embodiment", "()")

    def heldout_seed(self, index: int) -> int:
        return HELDOUT_SEED_BASE + 1000 * int(self.seed) + int(index)
