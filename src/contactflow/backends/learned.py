"""Adapters for the paper's learned models, loaded from a local directory (never downloaded).

Each raises ``MissingWeightsError`` (what, where, from where) when its files are absent and
``MissingDependencyError`` when its package is not installed. The default directory is
``$CONTACTFLOW_WEIGHTS/<model>`` (``~/.cache/contactflow/weights/<model>``).

None of these weights are available on the machines this project is developed on, so these
adapters are exercised only up to the point of loading; the calls into the models follow the
projects' published examples (named in each class).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from contactflow.backends.protocols import Box3D, FilterDecision, FrameObservation, InteractionSample
from contactflow.core.errors import MissingWeightsError, ValidationError, require
from contactflow.core.transforms import make_pose

SAM3_SOURCE = "https://github.com/facebookresearch/sam3 (checkpoint sam3.pt, Hugging Face facebook/sam3)"
WILDDET3D_SOURCE = "https://github.com/allenai/WildDet3D (Hugging Face allenai/WildDet3D checkpoint)"
ROBOINTER_SOURCE = "RoboInter (Li et al. 2026), the authors' released interaction-prediction checkpoint"


def default_weights_dir(model: str) -> Path:
    root = os.environ.get("CONTACTFLOW_WEIGHTS")
    return (Path(root).expanduser() if root else Path("~/.cache/contactflow/weights").expanduser()) / model


def _check_file(model: str, path: Path, source: str, hint: str = "") -> Path:
    if not path.is_file():
        raise MissingWeightsError(model, path, source, hint)
    return path


class SAM3Segmenter2D:
    """SAM3 text-prompted segmentation (``sam3`` package: ``build_sam3_image_model``,
    ``Sam3Processor.set_image`` / ``set_text_prompt``). The highest-scoring mask is returned.

    For the robot prompt the paper fine-tunes SAM3 on RoboEngine + 1000 annotated images; pass
    that checkpoint as ``checkpoint`` (same architecture).

    Args:
        checkpoint: the ``.pt`` file (default ``$CONTACTFLOW_WEIGHTS/sam3/sam3.pt``).
        device: torch device.
        min_score: masks below this score count as "not found" (empty mask).
    """

    name = "sam3"

    def __init__(self, checkpoint: str | Path | None = None, device: str = "cpu", min_score: float = 0.3):
        path = Path(checkpoint) if checkpoint else default_weights_dir("sam3") / "sam3.pt"
        self.checkpoint = _check_file("SAM3", path,
                                      SAM3_SOURCE)
        builder = require("sam3.model_builder", "sam3", "SAM3 segmentation")
        proc = require("sam3.model.sam3_image_processor", "sam3", "SAM3 segmentation")
        self.model = builder.build_sam3_image_model(checkpoint_path=str(self.checkpoint), device=device,
                                                    load_from_HF=False)
        self.processor = proc.Sam3Processor(self.model)
        self.min_score = min_score

    def segment(self, frame: FrameObservation, prompt: str, box: Box3D | None = None) -> np.ndarray:
        state = self.processor.set_image(Image.fromarray(np.asarray(frame.rgb, np.uint8)))
        out = self.processor.set_text_prompt(state=state, prompt=prompt)
        scores = np.asarray(out["scores"].detach().cpu().float()).reshape(-1)
        H, W = frame.camera.height, frame.camera.width
        if scores.size == 0 or scores.max() < self.min_score:
            return np.zeros((H, W), bool)
        masks = np.asarray(out["masks"].detach().cpu()).reshape(len(scores), -1, W)
        return masks[int(scores.argmax())][-H:].astype(bool)


class WildDet3DDetector3D:
    """WildDet3D promptable 3D detection with text prompts and (optional) metric depth.

    Expects the ``wilddet3d`` package and its checkpoint ``$CONTACTFLOW_WEIGHTS/wilddet3d/
    wilddet3d.pt``. The package's predictor is built from the checkpoint and called with the RGB
    image, the intrinsics, the depth and the nouns; its boxes (camera frame: center, size,
    rotation) are turned into world-frame ``Box3D`` here.
    """

    name = "wilddet3d"

    def __init__(self, checkpoint: str | Path | None = None, device: str = "cpu", min_score: float = 0.3):
        self.checkpoint = _check_file("WildDet3D", Path(checkpoint) if checkpoint else
                                      default_weights_dir("wilddet3d") / "wilddet3d.pt", WILDDET3D_SOURCE)
        api = require("wilddet3d", "wilddet3d", "WildDet3D 3D detection")
        self.predictor = api.build_predictor(str(self.checkpoint), device=device)
        self.min_score = min_score

    def detect(self, frame: FrameObservation, nouns: list[str]) -> list[Box3D]:
        out = self.predictor.predict(image=np.asarray(frame.rgb), intrinsics=frame.camera.K,
                                     depth=frame.depth, text_prompts=list(nouns))
        boxes = []
        for det in out:
            if float(det["score"]) < self.min_score:
                continue
            T_cam_box = make_pose(np.asarray(det["rotation"], float), np.asarray(det["center"], float))
            boxes.append(Box3D(str(det["label"]), frame.camera.T_world_cam @ T_cam_box,
                               np.asarray(det["size"], float), float(det["score"]), self.name))
        return boxes


class RobotInterFilter:
    """RoboInter interaction prediction as a filter: the model predicts per-frame interaction
    probabilities from the video; a sample is rejected when the temporal IoU between predicted
    interaction (probability > 0.5) and estimated contact is below ``min_iou``.

    Expects a TorchScript export ``$CONTACTFLOW_WEIGHTS/robointer/robointer.ts`` taking
    (1, T, 3, H, W) float RGB in [0, 1] and returning (1, T) logits.
    """

    name = "robointer"

    def __init__(self, checkpoint: str | Path | None = None, device: str = "cpu", min_iou: float = 0.3):
        self.checkpoint = _check_file("RoboInter", Path(checkpoint) if checkpoint else
                                      default_weights_dir("robointer") / "robointer.ts", ROBOINTER_SOURCE,
                                      hint="a TorchScript export of the released model")
        self.torch = torch
        self.device = device
        self.net = torch.jit.load(str(self.checkpoint), map_location=device).eval()
        self.min_iou = min_iou

    def judge(self, sample: InteractionSample) -> FilterDecision:
        if sample.rgb is None:
            raise ValidationError("sample.rgb", "the episode's RGB frames for RoboInter", "None")
        x = self.torch.from_numpy(np.ascontiguousarray(sample.rgb)).float().div(255).permute(0, 3, 1, 2)[None]
        with self.torch.no_grad():
            p = self.torch.sigmoid(self.net(x.to(self.device))).reshape(-1).cpu().numpy()
        pred = p > 0.5
        est = np.asarray(sample.contact_frames, bool)
        union = int((pred | est).sum())
        iou = 1.0 if union == 0 else float((pred & est).sum() / union)
        ok = iou >= self.min_iou
        return FilterDecision(ok, iou, "" if ok else f"RoboInter disagrees (temporal IoU {iou:.2f} < {self.min_iou})")
