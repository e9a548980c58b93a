"""The demo models' scenes: scripted Panda pick-and-place of a 5 cm cube into a tray
(``contactflow.sim``), 64x64 exterior camera at a fixed distance/elevation/azimuth (the look-at
point follows the scene), random cube hue, random cube and tray positions (so the target differs
per episode), 33 frames at 8 FPS, no scripted failures or distractors (docs/model.md).

``contactflow demo-model data`` writes them; the demo models were trained on seeds 0-199 and
evaluated on 1000-1019; ``contactflow demo`` simulates its held-out scenes with the same config.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from contactflow.core.errors import ValidationError
from contactflow.data.lerobot import LeRobotWriter
from contactflow.sim.config import AppearanceRanges, CameraRanges, SimConfig, TaskVariation, WorkspaceRanges
from contactflow.sim.runner import simulate_episode

FRAMINGS = {
    # the first demo models' camera: the cube spans ~6 px of a 64x64 frame
    "wide": (CameraRanges(distance=(0.7, 0.7), azimuth_deg=(0.0, 0.0), elevation_deg=(50.0, 50.0),
                          fov_deg=(45.0, 45.0), target_jitter=0.0), WorkspaceRanges()),
    # closer camera, cube and tray placed closer together so both stay in view: ~8 px cube at 64x64
    "close": (CameraRanges(distance=(0.5, 0.5), azimuth_deg=(0.0, 0.0), elevation_deg=(50.0, 50.0),
                           fov_deg=(45.0, 45.0), target_jitter=0.0),
              WorkspaceRanges(object_y=(-0.15, 0.15), tray_y=(-0.2, 0.2), min_separation=0.2, tray_scale=0.35)),
}
"""Camera and placement of the demo scenes, by name."""
DEMO_FRAMING = "close"
"""The framing the committed demo models were trained on (``contactflow demo`` and ``verify`` default)."""


def demo_sim_config(width: int = 64, height: int = 64, num_frames: int = 33, framing: str = DEMO_FRAMING):
    """The SimConfig of the demo data (see the module docstring); ``framing``: a :data:`FRAMINGS` name."""
    if framing not in FRAMINGS:
        raise ValidationError("framing", f"one of {sorted(FRAMINGS)}", repr(framing))
    camera, workspace = FRAMINGS[framing]
    return SimConfig(
        objects=("cube_small",), failure_rate=0.0, width=width, height=height, fps=8.0, num_frames=num_frames,
        camera=camera, workspace=workspace,
        appearance=AppearanceRanges(randomize_colors=True, object_saturation=(0.9, 1.0), object_value=(0.9, 1.0),
                                    table_gray=(0.6, 0.6), light_azimuth_deg=(45.0, 45.0),
                                    light_elevation_deg=(60.0, 60.0), ambient=(0.6, 0.6), diffuse=(0.45, 0.45),
                                    specular=(0.1, 0.1)),
        distractors=(0, 0))


def generate_demo_data(out: str | Path, episodes: int, first_seed: int = 0, progress: bool = True,
                       size: int = 64, embodiment: str | None = None, framing: str = DEMO_FRAMING,
                       grasp_height: tuple[float, float] | None = None, failure_rate: float = 0.0) -> Path:
    """Simulate ``episodes`` demo episodes (seeds ``first_seed ..``) into a LeRobot dataset at ``out``.

    ``size``: rendered width = height (clips are resized to the model's size when read);
    ``embodiment``: the robot (None: the SimConfig default, Panda); ``framing``: camera and placement
    (:data:`FRAMINGS`); ``grasp_height``: (low, high) m, the grasp point moves up by U(low, high)
    per episode (``TaskVariation.grasp_height``; None: the scripted grasp); ``failure_rate``: the
    fraction of episodes that run a scripted failure (missed grasp, dropped, knocked over; 0: the
    committed models' data, clean picks only).
    """
    config = demo_sim_config(width=size, height=size, framing=framing)
    if embodiment is not None:
        config = replace(config, embodiment=embodiment)
    if grasp_height is not None:
        config = replace(config, variation=TaskVariation(grasp_height=tuple(float(v) for v in grasp_height)))
    if failure_rate:
        config = replace(config, failure_rate=float(failure_rate))
    with LeRobotWriter(out, fps=config.fps, robot_type=config.embodiment) as writer:
        for seed in tqdm(range(first_seed, first_seed + episodes), desc="simulate", disable=not progress):
            writer.add_episode(simulate_episode(config, seed))
    return Path(out)
