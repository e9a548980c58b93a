"""Training clips: windows of 4k + 1 frames over Episodes with their contact flow.

Sources:

- a dataset of any format ``open_dataset`` reads (``dataset_options``: format, calibration ...)
  whose episodes carry ground-truth contact (``episode.ground_truth[ground_truth_key]``, world
  frame: the simulator's ``contact_patch``), or
- the same dataset plus an extraction output directory ``flow_dir`` (``contactflow extract
  --out``: ``flows/<id>.cflow.safetensors``, ``masks/<id>.agentmask.npz``; a flat folder of
  ``<id>.cflow.safetensors`` works too), used instead of the ground truth. Human
  demonstrations (TACO, OakInk2 roots: one episode per camera view) enter this way: frames from
  the dataset's reader, contact flow and hand masks from the human extraction's output.

Every window is resized so that it covers (height, width) and center-cropped, with the camera
intrinsics updated by ``Camera.resized`` / ``Camera.cropped`` so that the rasterized contact flow
(``contactflow.core.raster.rasterize``) stays aligned with the pixels. Agent masks come from the
segmentation (``CameraStream.agent_mask``); a pixel of the output is agent when any source pixel
under it is. Agent masks come from the dataset's segmentation when it names the actor (``robot/``,
``hand/`` labels), else from the extraction's ``masks/<id>.agentmask.npz`` (RLBench's masks are
unnamed object handles: the extraction's render of the robot is used); a source with neither is an error unless
``no_agent_mask`` (then the loss is not masked, stated in the config).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from contactflow.core.atomic import atomic_path, atomic_write_bytes
from contactflow.core.camera import check_same_camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.io import load_flow
from contactflow.data.readers.registry import episode_length, open_dataset
from contactflow.extract.robot.output import load_agent_masks, safe_name
from contactflow.model.configuration_contactflow import check_clip_frames
from contactflow.model.processor_contactflow import (
    CONTROL_SOURCES,
    ContactFlowProcessor,
    ProcessorConfig,
    ResizePlan,
    silhouette_control,
)

__all__ = ["CONTROL_SOURCES", "ClipDataConfig", "ContactFlowClipDataset", "resize_crop_mask", "resize_crop_rgb",
           "resize_plan", "silhouette_control"]

logger = logging.getLogger(__name__)


def extraction_file(flow_dir: str | Path, episode_id: str, kind: str) -> Path:
    """An episode's file in an extraction output ``flow_dir`` (``kind`` "flow" or "masks"):
    ``flows/<id>.cflow.safetensors`` / ``masks/<id>.agentmask.npz``, or the flow directly in the
    folder; the expected ``flows/`` / ``masks/`` path when none exists."""
    root, name = Path(flow_dir), safe_name(episode_id)
    sub, suffix = ("flows", ".cflow.safetensors") if kind == "flow" else ("masks", ".agentmask.npz")
    for path in (root / sub / f"{name}{suffix}", root / f"{name}{suffix}", root / f"{episode_id}{suffix}"):
        if path.is_file():
            return path
    return root / sub / f"{name}{suffix}"


@dataclass
class ClipDataConfig:
    """Where clips come from and how they are cut.

    Attributes:
        source: dataset path (LeRobot folder, DROID raw folder, LIBERO .hdf5: ``open_dataset``).
        flow_dir: extraction output with ``<episode_id>.cflow.safetensors``; None = ground truth.
        ground_truth_key: which ``episode.ground_truth`` flow to use when ``flow_dir`` is None.
        camera: camera name; None = the first static camera.
        num_frames: frames per window, 4k + 1 (paper: 49 at 8 FPS).
        frame_stride: take every n-th source frame (e.g. DROID 15 FPS -> ~8 FPS with 2); contact
            displacements are recomputed over the new step (``ContactFlow.resample``). None:
            ``round(dataset fps / target_fps)`` (at least 1), or 1 without ``target_fps``.
        window_stride: source frames between the starts of consecutive windows.
        height: output height, pixels.
        width: output width, pixels.
        splat_radius: raster splat radius, pixels (a dense patch needs 0; sparse points 1-2).
        episodes: episode ids or indices to use (None = all), e.g. a train/held-out split.
        cache_windows: keep prepared windows in memory (small datasets, many epochs).
        latents_dir: precomputed VAE latents (``precompute_latents``) to use instead of encoding.
        control_source: what the 7-channel control video holds: ``"contact_flow"`` (the
            rasterized contact flow, the paper's signal) or ``"robot_silhouette"`` (the baseline
            the paper argues against: the actor's rendered mask in the ``w`` channel, every other
            channel zero; embodiment-specific by construction).
        dataset_options: ``open_dataset`` keyword arguments for ``source`` (``format``,
            ``calibration``, ``extrinsics``, ``image_transform``); None: detected, none needed.
        no_agent_mask: train without agent masks when the source has none (no segmentation, no
            extraction masks); otherwise such a source is an error.
        target_fps: the clips' frame rate the model expects (its preset's ``fps``), used to choose
            ``frame_stride`` when that is None.
        reference_frame: items also hold ``reference``, the episode's frame 0 (the scene before the
            actor reached the object) at the clip's size, for a model with ``preset.reference_frame``
            (``TrainConfig.reference_frame`` sets it).
    """

    source: str = ""
    flow_dir: str | None = None
    ground_truth_key: str = "contact_patch"
    camera: str | None = None
    num_frames: int = 17
    frame_stride: int | None = 1
    window_stride: int = 8
    height: int = 64
    width: int = 64
    splat_radius: int = 0
    episodes: list | None = None
    cache_windows: bool = True
    latents_dir: str | None = None
    control_source: str = "contact_flow"
    dataset_options: dict | None = None
    no_agent_mask: bool = False
    target_fps: float | None = None
    reference_frame: bool = False

    def __post_init__(self):
        if self.control_source not in CONTROL_SOURCES:
            raise ValidationError("data.control_source", f"one of {CONTROL_SOURCES}", repr(self.control_source))
        check_clip_frames(self.num_frames, field="data.num_frames")
        for name in ("frame_stride", "window_stride", "height", "width"):
            v = getattr(self, name)
            if v is None and name == "frame_stride":
                continue
            if int(v) != v or v < 1:
                raise ValidationError(f"data.{name}", "a positive integer", repr(v))


# The geometry lives in the processor (model/processor_contactflow.py); these wrappers keep the
# older call signature for the demo's held-out evaluation.
def dataset_fps(dataset) -> float | None:
    """The frame rate of a reader's episodes (its ``fps``, else its first episode's)."""
    fps = getattr(dataset, "fps", None)
    if fps:
        return float(fps)
    return float(dataset.load_episode(0).fps) if len(dataset) else None


def resize_plan(src_width: int, src_height: int, width: int, height: int) -> tuple[int, int, int, int]:
    """(resized_width, resized_height, crop_left, crop_top) of :meth:`ResizePlan.cover`."""
    p = ResizePlan.cover(src_width, src_height, width, height)
    return p.resized_width, p.resized_height, p.left, p.top


def resize_crop_rgb(frame: np.ndarray, rw: int, rh: int, left: int, top: int, width: int, height: int) -> np.ndarray:
    """:meth:`ResizePlan.rgb` of an explicit plan."""
    return ResizePlan(frame.shape[1], frame.shape[0], rw, rh, left, top, width, height).rgb(frame)


def resize_crop_mask(mask: np.ndarray, rw: int, rh: int, left: int, top: int, width: int, height: int) -> np.ndarray:
    """:meth:`ResizePlan.mask` of an explicit plan."""
    return ResizePlan(mask.shape[1], mask.shape[0], rw, rh, left, top, width, height).mask(mask)


def data_processor(config: ClipDataConfig, fps: float, train_source_size: tuple[int, int] | None = None,
                   train_embodiments: tuple[str, ...] = ()) -> ContactFlowProcessor:
    """The processor of a training data configuration (saved with the checkpoint trained on it)."""
    return ContactFlowProcessor(ProcessorConfig(
        height=config.height, width=config.width, num_frames=config.num_frames, frame_stride=config.frame_stride,
        fps=fps, splat_radius=config.splat_radius, control_source=config.control_source,
        train_source_size=train_source_size, train_embodiments=train_embodiments))


class ContactFlowClipDataset(torch.utils.data.Dataset):
    """Windows of (video, control video, agent mask) for training.

    Items are dicts: ``video`` (3, T, H, W) float32 in [-1, 1]; ``control`` (7, T, H, W) float32
    (camera frame, meters, zeros where no point); ``agent_mask`` (T, H, W) float32 (1 = actor);
    ``prompt`` str; ``episode_id`` str; ``start`` int (first source frame); plus the precomputed
    latents when ``latents_dir`` is set.
    """

    def __init__(self, config: ClipDataConfig):
        self.dataset = open_dataset(config.source, **(config.dataset_options or {}))
        self.source_fps = dataset_fps(self.dataset)
        if config.frame_stride is None:
            stride = 1 if not config.target_fps or not self.source_fps else max(1, round(self.source_fps /
                                                                                         config.target_fps))
            config = dataclasses.replace(config, frame_stride=stride)
        self.config = config
        ids = self.dataset.episode_ids
        ids = list(ids() if callable(ids) else ids)
        if config.episodes is not None:
            chosen = []
            for e in config.episodes:
                eid = ids[e] if isinstance(e, int) else str(e)
                if eid not in ids:
                    raise ValidationError("data.episodes", f"ids of {config.source}", repr(e))
                chosen.append(eid)
            ids = chosen
        self.episode_ids = ids
        span = (config.num_frames - 1) * config.frame_stride + 1
        self.windows: list[tuple[str, int]] = []
        for eid in ids:
            length = episode_length(self.dataset, eid)
            self.windows.extend((eid, s) for s in range(0, length - span + 1, config.window_stride))
        if not self.windows:
            raise ValidationError("data", f"episodes with at least {span} frames ({config.num_frames} frames at "
                                          f"frame stride {config.frame_stride}) in {config.source}",
                                  f"{len(ids)} episodes, none long enough")
        self._episodes: OrderedDict = OrderedDict()
        self._masks: dict[str, np.ndarray] = {}
        self._references: dict[str, np.ndarray] = {}  # episode id -> its frame 0 at clip size
        self._cache: dict[int, dict] = {}
        self._latents = self._open_latents() if config.latents_dir else None
        fps = float(getattr(self.dataset, "fps", 0) or 0) / config.frame_stride
        self.processor = data_processor(config, fps if fps > 0 else 8.0)
        self._source_size: tuple[int, int] | None = None
        self._embodiments: set[str] = set()
        self._mask_origins: dict[int, str] = {}
        self._mask_origin = ""

    def __len__(self) -> int:
        return len(self.windows)

    def _episode(self, eid: str):
        if eid not in self._episodes:
            self._episodes[eid] = self.dataset.load_episode(eid)
            while len(self._episodes) > 2:
                self._episodes.popitem(last=False)
        return self._episodes[eid]

    def _extraction_file(self, episode_id: str, kind: str) -> Path:
        return extraction_file(self.config.flow_dir, episode_id, kind)

    def _agent_masks(self, episode, stream, frames) -> np.ndarray | None:
        """(T, H_src, W_src) bool actor masks of the window at the source resolution (the processor
        cuts them): a segmentation naming the actor, else extraction masks, else a segmentation
        without actor labels (empty masks, said in the origin), None with ``no_agent_mask``, else an
        error."""
        c = self.config
        if stream.has_agent_labels:
            self._mask_origin = "segmentation"
            return np.stack([stream.agent_mask(t) for t in frames])
        path = self._extraction_file(episode.episode_id, "masks") if c.flow_dir is not None else None
        if path is not None and path.is_file():
            self._mask_origin = "extraction masks"
            if episode.episode_id not in self._masks:
                self._masks = {episode.episode_id: load_agent_masks(path)}
            masks = self._masks[episode.episode_id]
            want = (episode.num_frames, stream.camera.height, stream.camera.width)
            if masks.shape != want:
                raise ValidationError("agent masks", f"shape {want} (frames, camera {stream.name}'s height, width)",
                                      f"shape {masks.shape}", path)
            return np.stack([masks[t] for t in frames])
        if stream.segmentation is not None:
            self._mask_origin = "segmentation without robot/hand labels (empty masks)"
            return np.stack([stream.agent_mask(t) for t in frames])
        if c.no_agent_mask:
            self._mask_origin = "none (--no-agent-mask: unmasked loss)"
            return None
        raise ValidationError(
            f"agent masks of episode {episode.episode_id}",
            "the dataset's segmentation, or the extraction's masks/<id>.agentmask.npz in data.flow_dir "
            "(contactflow extract --out DIR; train --flow-dir DIR), or --no-agent-mask to train unmasked",
            "neither" if path is None else f"no segmentation and no {path}", self.config.source)

    @property
    def mask_sources(self) -> dict[str, int]:
        """Where the agent masks of the windows prepared so far came from -> window count."""
        counts: dict[str, int] = {}
        for origin in self._mask_origins.values():
            counts[origin] = counts.get(origin, 0) + 1
        return counts

    def _flow(self, episode):
        c = self.config
        if c.flow_dir is not None:
            path = self._extraction_file(episode.episode_id, "flow")
            if not path.is_file():
                raise FileFormatError(path, f"no contact flow for episode {episode.episode_id}")
            return load_flow(path)
        if c.ground_truth_key not in episode.ground_truth:
            raise ValidationError(f"episode {episode.episode_id}.ground_truth",
                                  f"a '{c.ground_truth_key}' flow, or an extraction output in data.flow_dir "
                                  "(contactflow extract --out DIR; train --flow-dir DIR)",
                                  f"keys {sorted(episode.ground_truth)}", c.source)
        return episode.ground_truth[c.ground_truth_key]

    def window(self, index: int) -> dict:
        """The prepared window (numpy arrays + camera), uncached, cut and scaled by :attr:`processor`."""
        c = self.config
        eid, start = self.windows[index]
        episode = self._episode(eid)
        stream = episode.camera_stream(c.camera)
        frames = [start + i * c.frame_stride for i in range(c.num_frames)]
        span = (c.num_frames - 1) * c.frame_stride + 1
        flow = self._flow(episode)
        if c.flow_dir is not None:  # the flow is rasterized through the stream's camera: it must be the flow's
            check_same_camera(flow.camera, stream.camera, self._extraction_file(eid, "flow"),
                              f"data.flow_dir (camera {stream.name})")
        flow = flow.crop(start, span).resample(c.frame_stride)
        rgb = np.stack([np.asarray(stream.rgb[t]) for t in frames])
        agent = self._agent_masks(episode, stream, frames)
        self._mask_origins[index] = self._mask_origin
        w = self.processor.window(rgb, stream.camera, flow, agent)
        objects = None  # the manipulated object's pixels (segmentation labels object/), for object_weight
        if stream.segmentation is not None:
            ids = stream.label_ids("object/")
            objects = np.stack([w["plan"].mask(np.isin(stream.segmentation[t], ids)) for t in frames])
        if self._source_size is None:
            self._source_size = (stream.camera.width, stream.camera.height)
        if episode.robot is not None:
            self._embodiments.add(episode.robot.embodiment)
        elif episode.hands:
            self._embodiments.add("human")
        reference = None
        if c.reference_frame:
            if eid not in self._references:
                self._references[eid] = w["plan"].rgb(np.asarray(stream.rgb[0]))
            reference = self._references[eid]
        return {"rgb": w["rgb"], "control": w["control"], "agent_mask": w["agent_mask"], "object_mask": objects,
                "camera": w["camera"], "flow": flow, "prompt": episode.language or "", "episode_id": eid,
                "start": start, "episode": episode, "reference": reference}

    def checkpoint_processor(self) -> ContactFlowProcessor:
        """:attr:`processor` plus what the windows read so far say about the training inputs (source
        frame size, embodiments), for the out-of-distribution warning at inference."""
        if self._source_size is None:
            self.window(0)
        return data_processor(self.config, self.processor.config.fps, self._source_size, tuple(self._embodiments))

    def __getitem__(self, index: int) -> dict:
        if index in self._cache:
            w = self._cache[index]
        else:
            full = self.window(index)
            control = np.ascontiguousarray(full["control"])  # (T, 7, H, W), sparse
            flat = np.flatnonzero(control.any(axis=1))  # pixels (over T, H, W) holding a point
            T, C, H, W = control.shape
            values = control.transpose(1, 0, 2, 3).reshape(C, -1)[:, flat]
            # compact form: uint8 RGB, sparse control, bool mask (~0.3 MB per 17x64x64 window)
            w = {"rgb": full["rgb"], "control_index": flat, "control_values": values, "shape": (T, C, H, W),
                 "agent_mask": full["agent_mask"], "object_mask": full["object_mask"], "prompt": full["prompt"],
                 "episode_id": full["episode_id"],
                 "start": int(full["start"]), "reference": full["reference"]}
            if self.config.cache_windows:
                self._cache[index] = w
        T, C, H, W = w["shape"]
        control = torch.zeros(C, T * H * W)
        control[:, torch.from_numpy(w["control_index"])] = torch.from_numpy(w["control_values"])
        item = {
            "video": self.processor.to_model(w["rgb"]),
            "control": control.reshape(C, T, H, W),
            "agent_mask": torch.from_numpy(w["agent_mask"].astype(np.float32)),
            "object_mask": (torch.zeros(T, H, W) if w["object_mask"] is None
                            else torch.from_numpy(w["object_mask"].astype(np.float32))),
            "prompt": w["prompt"], "episode_id": w["episode_id"], "start": w["start"],
        }
        if w["reference"] is not None:
            item["reference"] = self.processor.to_model(w["reference"])[0]  # (3, 1, H, W)
        if self._latents is not None:
            item.update(self._load_latents(index))
        return item

    def warm(self, progress: bool = False) -> None:
        """Prepare every window once, in episode order (each episode is read once), into the cache."""
        if not self.config.cache_windows:
            return
        saved, self._latents = self._latents, None
        try:
            for i in tqdm(range(len(self)), desc="prepare windows", disable=not progress):
                self[i]
        finally:
            self._latents = saved

    # ------------------------------------------------------------------ precomputed latents
    def _manifest(self) -> dict:
        d = dataclasses.asdict(self.config)
        d.pop("latents_dir")
        d.pop("cache_windows")
        d.pop("control_source")  # latents encode the video only; any control may train on them
        d.pop("no_agent_mask")
        d.pop("target_fps")  # only chooses frame_stride, which is recorded
        d.pop("reference_frame")  # the reference is encoded at training time, not stored with the latents
        if d.get("dataset_options") is None:  # manifests written before the field existed stay valid
            d.pop("dataset_options")
        return {"data": d, "windows": [list(w) for w in self.windows]}

    def _open_latents(self) -> Path:
        root = Path(self.config.latents_dir)
        path = root / "manifest.json"
        if not path.is_file():
            raise FileFormatError(path, "no precomputed latents here "
                                        "(run `contactflow train ... --precompute-latents`)")
        saved = json.loads(path.read_text())
        if saved.get("data") != self._manifest()["data"] or saved.get("windows") != self._manifest()["windows"]:
            raise FileFormatError(path, "latents were computed for other data settings or windows")
        return root

    def _load_latents(self, index: int) -> dict:
        path = self._latents / f"{index:07d}.safetensors"
        if not path.is_file():
            raise FileFormatError(path, "missing precomputed latent")
        return {f"lat_{k}": v for k, v in load_file(str(path)).items()}


class MixedClipDataset(torch.utils.data.ConcatDataset):
    """Several clip sources trained together with sampling weights (``train --data A --data B --mix 0.7,0.3``).

    Items are those of the sources, indexed one after the other; ``weights`` (one per source,
    normalized) say how often the trainer's ``WeightedEpochSampler`` draws from each. Every
    source cuts clips of the same size (the first source's ``num_frames``, ``height``, ``width``).
    """

    def __init__(self, datasets: list[ContactFlowClipDataset], weights: list[float]):
        if len(datasets) != len(weights) or not datasets:
            raise ValidationError("mix", f"one weight per data source ({len(datasets)})", f"{len(weights)} weights")
        w = np.asarray(weights, np.float64)
        if not (np.isfinite(w).all() and (w >= 0).all() and w.sum() > 0):
            raise ValidationError("mix", "non-negative weights with a positive sum", f"{list(weights)}")
        first = datasets[0].config
        for ds in datasets[1:]:
            c = ds.config
            if (c.num_frames, c.height, c.width) != (first.num_frames, first.height, first.width):
                raise ValidationError(f"data source {c.source}", f"clips {first.num_frames}x{first.height}x"
                                      f"{first.width} (the first source's)", f"{c.num_frames}x{c.height}x{c.width}")
        super().__init__(datasets)
        self.sources = list(datasets)
        self.weights = (w / w.sum()).tolist()
        self.config = first
        self.source_fps = datasets[0].source_fps
        self.episode_ids = [e for ds in datasets for e in ds.episode_ids]

    @property
    def processor(self) -> ContactFlowProcessor:
        """The first source's processor (every source cuts clips of the same size)."""
        return self.sources[0].processor

    def checkpoint_processor(self) -> ContactFlowProcessor:
        """The first source's checkpoint processor (see :meth:`ContactFlowClipDataset.checkpoint_processor`)
        with the embodiments of every source (``"human"`` for hand demonstrations)."""
        first = self.sources[0].checkpoint_processor()
        seen = {e for ds in self.sources for e in ds.checkpoint_processor().config.train_embodiments}
        return data_processor(self.config, first.config.fps, first.config.train_source_size, tuple(sorted(seen)))

    def warm(self, progress: bool = False) -> None:
        for ds in self.sources:
            ds.warm(progress)


def vae_fingerprint(vae) -> str:
    """A short hash of a VAE's weights: precomputed latents are only valid for the VAE that made them."""
    h = hashlib.sha256()
    for name, tensor in sorted(vae.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def check_latents_vae(latents_dir: str | Path, vae) -> None:
    """Raise unless the latents in ``latents_dir`` were encoded by ``vae`` (when the manifest says)."""
    path = Path(latents_dir) / "manifest.json"
    saved = json.loads(path.read_text()).get("vae") if path.is_file() else None
    if saved is None:
        return
    mine = vae_fingerprint(vae)
    if saved != mine:
        raise FileFormatError(path, f"latents were encoded by another VAE (fingerprint {saved}, this model's VAE is "
                                    f"{mine}): precompute them again into another folder")


@torch.no_grad()
def precompute_latents(model, dataset: ContactFlowClipDataset, out_dir: str | Path, progress: bool = True) -> Path:
    """Encode every window once with the frozen VAE into ``out_dir`` (one safetensors per window).

    The files hold ``latents`` and the first-frame conditioning latents of the model's scheme;
    training with ``latents_dir=out_dir`` then skips the VAE. ``manifest.json`` records the data
    settings, the windows and the VAE's fingerprint. A folder whose manifest matches is reused as
    it is; an interrupted run (``manifest.partial.json``) resumes, keeping the files it finished
    (each written atomically); a folder made for other data or another VAE raises.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    expected = {**dataset._manifest(), "vae": vae_fingerprint(model.vae)}
    names = [out / f"{i:07d}.safetensors" for i in range(len(dataset))]
    done, partial = out / "manifest.json", out / "manifest.partial.json"
    for path in (done, partial):
        if path.is_file() and json.loads(path.read_text()) != expected:
            raise FileFormatError(path, "this folder holds latents for other data settings, windows or another VAE: "
                                        "use another folder or delete it")
    if done.is_file() and all(n.is_file() for n in names):
        logger.info("%s: latents of all %d windows are up to date; reused", out, len(names))
        return out
    atomic_write_bytes(partial, json.dumps(expected).encode())
    saved_latents_dir = dataset._latents
    dataset._latents = None
    try:
        todo = [i for i, n in enumerate(names) if not n.is_file()]
        if len(todo) < len(names):
            logger.info("%s: resuming, %d of %d windows already encoded", out, len(names) - len(todo), len(names))
        for i in tqdm(todo, desc="encode latents", disable=not progress):
            item = dataset[i]
            cond = model.condition_latents(item["video"][None].to(model.device))
            with atomic_path(names[i]) as tmp:
                save_file({k: v[0].cpu().contiguous() for k, v in cond.items()}, str(tmp))
    finally:
        dataset._latents = saved_latents_dir
    atomic_write_bytes(done, json.dumps(expected).encode())
    partial.unlink(missing_ok=True)
    return out
