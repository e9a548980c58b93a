"""LPIPS (Zhang et al. 2018, v0.1) in plain torch, and its masked per-frame form.

The network is the official one: inputs in [-1, 1] go through the fixed scaling layer
(shift [-.030, -.088, -.188], scale [.458, .448, .450]), an ImageNet trunk (AlexNet or VGG16, the
torchvision layer layout so its state dict loads as is) tapped after each of its 5 ReLU stages,
channel-wise unit normalization, squared difference, a learned 1x1 linear head per stage, bilinear
upsampling of each stage's map to the input size (``spatial=True``) and the sum over stages.

Masked LPIPS of a frame: the excluded (agent) region is filled with the same mid-gray in both
images (so the network never sees the agent, and a prediction wrong only under the agent scores 0),
then the spatial map is averaged over the valid pixels. A clip's value is the mean over its frames.

Weights (trunk + linear heads) come from the registry (``torchvision_alexnet`` + ``lpips_alex_lin``,
or the VGG pair); tests inject a tiny random trunk instead.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.metrics import weights as W
from contactflow.metrics.masked import check_valid

SHIFT = (-0.030, -0.088, -0.188)
SCALE = (0.458, 0.448, 0.450)
FILL_VALUE = 128  # uint8 mid-gray written into the excluded region of both images

# torchvision `features` layouts: (kind, args) per layer; taps = index after which a stage ends.
_ALEX = [("conv", 3, 64, 11, 4, 2), ("relu",), ("pool", 3, 2), ("conv", 64, 192, 5, 1, 2), ("relu",),
         ("pool", 3, 2), ("conv", 192, 384, 3, 1, 1), ("relu",), ("conv", 384, 256, 3, 1, 1), ("relu",),
         ("conv", 256, 256, 3, 1, 1), ("relu",)]
_ALEX_TAPS = (2, 5, 8, 10, 12)
_ALEX_CHANNELS = (64, 192, 384, 256, 256)


def _vgg16_layout():
    layers, c_in = [], 3
    for v in (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512):
        if v == "M":
            layers.append(("pool", 2, 2))
        else:
            layers += [("conv", c_in, v, 3, 1, 1), ("relu",)]
            c_in = v
    return layers


_VGG = _vgg16_layout()
_VGG_TAPS = (4, 9, 16, 23, 30)
_VGG_CHANNELS = (64, 128, 256, 512, 512)

NETS = {"alex": (_ALEX, _ALEX_TAPS, _ALEX_CHANNELS, "torchvision_alexnet", "lpips_alex_lin"),
        "vgg": (_VGG, _VGG_TAPS, _VGG_CHANNELS, "torchvision_vgg16", "lpips_vgg_lin")}


class TapTrunk(nn.Module):
    """A ``features`` Sequential (torchvision layout) returning the activations at ``taps``.

    Args:
        layout: layer descriptions ``("conv", c_in, c_out, k, stride, pad)``, ``("relu",)``, ``("pool", k, s)``.
        taps: the stage ends (exclusive indices into ``features``), one feature map per tap.
    """

    def __init__(self, layout: Sequence[tuple], taps: Sequence[int]):
        super().__init__()
        layers = []
        for spec in layout:
            if spec[0] == "conv":
                _, c_in, c_out, k, s, p = spec
                layers.append(nn.Conv2d(c_in, c_out, k, stride=s, padding=p))
            elif spec[0] == "relu":
                layers.append(nn.ReLU(inplace=False))
            else:
                layers.append(nn.MaxPool2d(kernel_size=spec[1], stride=spec[2]))
        self.features = nn.Sequential(*layers)
        self.taps = tuple(taps)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        out, start = [], 0
        for tap in self.taps:
            for layer in self.features[start:tap]:
                x = layer(x)
            out.append(x)
            start = tap
        return out


class _LinearHead(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        # Same structure (and so the same state-dict keys, `model.1.weight`) as lpips' NetLinLayer.
        self.model = nn.Sequential(nn.Dropout(), nn.Conv2d(channels, 1, 1, bias=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


class LPIPS(nn.Module):
    """LPIPS distance network.

    Args:
        trunk: module mapping (B, 3, H, W) scaled images to a list of feature maps (one per stage).
        channels: channel count of each stage (one linear head each).
    """

    def __init__(self, trunk: nn.Module, channels: Sequence[int]):
        super().__init__()
        self.trunk = trunk
        self.channels = tuple(channels)
        self.heads = nn.Module()
        for i, c in enumerate(self.channels):
            self.heads.add_module(f"lin{i}", _LinearHead(c))
        self.register_buffer("shift", torch.tensor(SHIFT).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor(SCALE).view(1, 3, 1, 1))
        self.eval()

    def forward(self, x0: torch.Tensor, x1: torch.Tensor) -> torch.Tensor:
        """Spatial LPIPS map (B, 1, H, W) of two (B, 3, H, W) batches in [-1, 1].

        Both batches go through the trunk as one (2B, 3, H, W) batch (one pass of the weights).
        """
        feats = self.trunk((torch.cat([x0, x1]) - self.shift) / self.scale)
        if len(feats) != len(self.channels):
            raise ValidationError("LPIPS trunk output", f"{len(self.channels)} feature maps", f"{len(feats)}")
        total = None
        for i, (a, b) in enumerate(f.chunk(2) for f in feats):
            a = a / (torch.sqrt((a * a).sum(dim=1, keepdim=True)) + 1e-10)
            b = b / (torch.sqrt((b * b).sum(dim=1, keepdim=True)) + 1e-10)
            d = getattr(self.heads, f"lin{i}")((a - b) ** 2)
            d = nn.functional.interpolate(d, size=x0.shape[2:], mode="bilinear", align_corners=False)
            total = d if total is None else total + d
        return total

    @classmethod
    def random(cls, net: str = "alex", seed: int = 0) -> LPIPS:
        """Full-size architecture with random weights (non-negative heads): for timing and wiring only."""
        layout, taps, channels, _, _ = _net(net)
        with torch.random.fork_rng(devices=[]):  # leave the caller's RNG state alone
            torch.manual_seed(seed)
            model = cls(TapTrunk(layout, taps), channels)
            with torch.no_grad():
                for i in range(len(channels)):
                    getattr(model.heads, f"lin{i}").model[1].weight.uniform_(0.0, 1.0 / channels[i])
        return model

    @classmethod
    def from_files(cls, net: str, trunk_path: str | Path, heads_path: str | Path) -> LPIPS:
        """Load a torchvision trunk state dict and LPIPS v0.1 linear heads (``lin{i}.model.1.weight``)."""
        layout, taps, channels, _, _ = _net(net)
        model = cls(TapTrunk(layout, taps), channels)
        trunk_state = _load_state(trunk_path)
        features = {k: v for k, v in trunk_state.items() if k.startswith("features.")}
        _load_into(model.trunk, features, trunk_path)
        _load_into(model.heads, _load_state(heads_path), heads_path)
        return model.eval()

    @classmethod
    def from_pretrained(cls, net: str = "alex", root: str | Path | None = None) -> LPIPS:
        """The official LPIPS from the weights registry (raises MissingWeightsError when absent)."""
        _, _, _, trunk_name, heads_name = _net(net)
        return cls.from_files(net, W.resolve(trunk_name, root), W.resolve(heads_name, root))


def _net(net: str):
    if net not in NETS:
        raise ValidationError("lpips net", f"one of {sorted(NETS)}", repr(net))
    return NETS[net]


def _load_state(path: str | Path) -> dict:
    try:
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for foreign files
        raise FileFormatError(path, f"not a torch state dict: {exc}") from exc
    if not isinstance(state, dict):
        raise FileFormatError(path, f"expected a state dict, found {type(state).__name__}")
    return state


def _load_into(module: nn.Module, state: dict, path: str | Path) -> None:
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise FileFormatError(path, f"state dict does not fit the LPIPS layout: {exc}") from exc


LPIPSFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def fill_excluded(frames: np.ndarray, valid: np.ndarray | None, fill: int = FILL_VALUE) -> np.ndarray:
    """Copy of (T, H, W, 3) uint8 frames with the pixels outside (T, H, W) ``valid`` set to ``fill``."""
    if valid is None:
        return frames
    out = np.array(frames, copy=True)
    out[~valid.astype(bool)] = fill
    return out


def filled_pair(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None, source=None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Check a (pred, gt, valid) clip triple and fill the excluded region identically in both,
    as the network metrics (LPIPS, DreamSim) see them."""
    if pred.shape != gt.shape:
        raise ValidationError("pred", f"the ground truth's shape {gt.shape}", f"shape {pred.shape}", source)
    T, H, Wd = pred.shape[:3]
    if valid is not None:
        if valid.shape != (T, H, Wd):
            raise ValidationError("mask", f"shape {(T, H, Wd)}", f"shape {valid.shape}", source)
        for t in range(T):
            check_valid(valid[t], (H, Wd), f"{source or 'clip'} frame {t}")
    return fill_excluded(pred, valid), fill_excluded(gt, valid)


def _to_unit(frames: np.ndarray, device) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(frames)).to(device).permute(0, 3, 1, 2).float() / 127.5 - 1.0


def lpips_frames(
    pred: np.ndarray,
    gt: np.ndarray,
    valid: np.ndarray | None,
    net: LPIPSFn,
    batch_size: int = 8,
    device: str | torch.device = "cpu",
    source: str | Path | None = None,
) -> np.ndarray:
    """Per-frame masked LPIPS (T,) of two (T, H, W, 3) uint8 clips.

    Args:
        pred, gt: the clips.
        valid: (T, H, W) bool, True where scored; None scores everything.
        net: an :class:`LPIPS` or any callable mapping two (B, 3, H, W) [-1, 1] batches to a
            (B, 1, H, W) distance map.
        batch_size: frames per forward pass.
        device: where to run.
        source: named in error messages.
    """
    p, g = filled_pair(pred, gt, valid, source)
    T, H, Wd = p.shape[:3]
    if isinstance(net, nn.Module):
        net.eval()
    values = np.empty(T, dtype=np.float64)
    with torch.no_grad():
        for start in range(0, T, batch_size):
            sl = slice(start, start + batch_size)
            n = len(p[sl])
            try:
                m = net(_to_unit(p[sl], device), _to_unit(g[sl], device))
            except RuntimeError as exc:  # e.g. frames smaller than the trunk's receptive field
                raise ValidationError("frame", "frames the LPIPS network can process", f"{Wd}x{H}: {exc}",
                                      source) from exc
            if tuple(m.shape) != (n, 1, H, Wd):
                raise ValidationError("LPIPS map", f"shape ({n}, 1, {H}, {Wd})", f"shape {tuple(m.shape)}", source)
            m = m[:, 0].double()
            if valid is None:
                values[sl] = m.mean(dim=(1, 2)).cpu().numpy()
            else:  # mean over the valid pixels of each frame, on the device (where, not multiply)
                v = torch.from_numpy(np.ascontiguousarray(valid[sl])).to(m.device)
                total = torch.where(v, m, torch.zeros((), dtype=m.dtype, device=m.device)).sum(dim=(1, 2))
                values[sl] = (total / v.sum(dim=(1, 2))).cpu().numpy()
    return values
