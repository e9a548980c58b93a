"""Registry of the pretrained files the network metrics need, and where to find them locally.

Weights are looked up in ``$CONTACTFLOW_WEIGHTS`` (default ``~/.cache/contactflow/weights``) and are
never downloaded unless :func:`download` is called explicitly (``contactflow evaluate
--download-weights``). A missing file raises :class:`MissingWeightsError` naming the expected path
and the source; a file whose checksum differs from the registered one raises
:class:`WeightsChecksumError`.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

from contactflow.core.errors import ContactFlowError, FileFormatError, MissingWeightsError

ENV_VAR = "CONTACTFLOW_WEIGHTS"
DEFAULT_DIR = Path("~/.cache/contactflow/weights")


class WeightsChecksumError(FileFormatError):
    """A weights file is present but its sha256 differs from the registered one."""


@dataclass(frozen=True)
class WeightSpec:
    """One pretrained file (or folder) a metric needs.

    Attributes:
        name: registry key, e.g. ``"i3d_torchscript"``.
        filename: file name (or folder name, see ``members``) under the weights directory.
        sha256: expected sha256 hex digest of the file. A shorter hex string is a *prefix* of the
            digest (torchvision's convention: its file names carry the first 8 hex digits).
            ``None`` means unverified: we could not confirm a checksum, so none is checked.
        url: where the file comes from (for the error message and ``download``).
        license: the license of the weights, as stated by their source.
        description: what the file is and which metric uses it.
        members: for a folder spec, the entries that must exist inside it (no checksum then).
    """

    name: str
    filename: str
    sha256: str | None
    url: str
    license: str
    description: str = ""
    members: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self):
        if self.sha256 is not None:
            digest = self.sha256.lower()
            if not digest or any(c not in "0123456789abcdef" for c in digest) or len(digest) > 64:
                raise ContactFlowError(f"weight spec '{self.name}': sha256 must be hex, found {self.sha256!r}")
            object.__setattr__(self, "sha256", digest)

    @property
    def is_folder(self) -> bool:
        return bool(self.members)


REGISTRY: dict[str, WeightSpec] = {}


def register(spec: WeightSpec) -> WeightSpec:
    """Add (or replace) a spec in the registry and return it."""
    REGISTRY[spec.name] = spec
    return spec


def get_spec(name: str) -> WeightSpec:
    """The registered spec called ``name`` (raises ContactFlowError listing the known names)."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ContactFlowError(f"no weights named '{name}' in the registry; known: {sorted(REGISTRY)}") from None


def weights_dir(root: str | Path | None = None) -> Path:
    """The weights directory: ``root`` if given, else ``$CONTACTFLOW_WEIGHTS``, else the default."""
    if root is not None:
        return Path(root).expanduser()
    env = os.environ.get(ENV_VAR)
    return Path(env).expanduser() if env else DEFAULT_DIR.expanduser()


def expected_path(spec: WeightSpec | str, root: str | Path | None = None) -> Path:
    """Where ``spec`` is expected on disk (whether or not it is there)."""
    spec = get_spec(spec) if isinstance(spec, str) else spec
    return weights_dir(root) / spec.filename


def sha256_of(path: str | Path, chunk_bytes: int = 1 << 20) -> str:
    """The sha256 hex digest of a file, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(chunk_bytes), b""):
            h.update(chunk)
    return h.hexdigest()


_verified: dict[tuple[str, int, int], str] = {}  # (path, size, mtime_ns) -> digest, hashed once per process


def _digest_cached(path: Path) -> str:
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _verified:
        _verified[key] = sha256_of(path)
    return _verified[key]


def _missing_members(spec: WeightSpec, path: Path) -> list[str]:
    return [m for m in spec.members if not (path / m).exists()]


def is_available(spec: WeightSpec | str, root: str | Path | None = None) -> bool:
    """True when the file (or every member of the folder) exists; the checksum is not checked."""
    spec = get_spec(spec) if isinstance(spec, str) else spec
    path = expected_path(spec, root)
    if spec.is_folder:
        return path.is_dir() and not _missing_members(spec, path)
    return path.is_file()


def resolve(spec: WeightSpec | str, root: str | Path | None = None, verify: bool = True) -> Path:
    """The local path of ``spec``, checked.

    Args:
        spec: a WeightSpec or a registry name.
        root: the weights directory (default: ``$CONTACTFLOW_WEIGHTS`` or ``~/.cache/contactflow/weights``).
        verify: check the sha256 when the spec has one.

    Raises:
        MissingWeightsError: the file (or a folder member) is not there.
        WeightsChecksumError: the file's sha256 does not match the registered digest.
    """
    spec = get_spec(spec) if isinstance(spec, str) else spec
    path = expected_path(spec, root)
    if spec.is_folder:
        if not path.is_dir():
            raise MissingWeightsError(spec.name, path, spec.url, hint=f"a folder holding {', '.join(spec.members)}")
        missing = _missing_members(spec, path)
        if missing:
            raise MissingWeightsError(spec.name, path, spec.url, hint=f"missing inside it: {', '.join(missing)}")
        return path
    if not path.is_file():
        hint = f"set ${ENV_VAR} to use another directory" if ENV_VAR not in os.environ else ""
        raise MissingWeightsError(spec.name, path, spec.url, hint=hint)
    if verify and spec.sha256 is not None:
        digest = _digest_cached(path)
        if not digest.startswith(spec.sha256):
            raise WeightsChecksumError(
                path, f"sha256 mismatch for '{spec.name}': expected {spec.sha256}..., found {digest} "
                      f"(a corrupt or different file; fetch it again from {spec.url})")
    return path


def download(spec: WeightSpec | str, root: str | Path | None = None, timeout_s: float = 60.0) -> Path:
    """Fetch ``spec`` from its URL into the weights directory (only ever called on user request).

    The file is written to a temporary name, checked against the registered sha256 (when known),
    then renamed into place. Folder specs (archives to unpack) are not downloaded automatically.
    """
    spec = get_spec(spec) if isinstance(spec, str) else spec
    if spec.is_folder:
        raise ContactFlowError(f"'{spec.name}' is a folder of files; fetch {spec.url} and unpack it into "
                               f"{expected_path(spec, root)} by hand")
    path = expected_path(spec, root)
    if path.is_file():
        return resolve(spec, root)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    try:
        with urllib.request.urlopen(spec.url, timeout=timeout_s) as response, open(tmp, "wb") as out:
            shutil.copyfileobj(response, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise MissingWeightsError(spec.name, path, spec.url, hint=f"download failed: {exc}") from exc
    digest = sha256_of(tmp)
    if spec.sha256 is not None and not digest.startswith(spec.sha256):
        tmp.unlink(missing_ok=True)
        raise WeightsChecksumError(path, f"downloaded file has sha256 {digest}, expected {spec.sha256}...")
    os.replace(tmp, path)
    return path


# --- the registered weights ---------------------------------------------------------------------
# Checksums: torchvision's file names carry the first 8 hex digits of the sha256, which torchvision
# itself verifies; those prefixes are registered. For the others we could not confirm a digest, so
# they are unverified (None) rather than invented.

LPIPS_ALEX_LIN = register(WeightSpec(
    name="lpips_alex_lin", filename="lpips/v0.1/alex.pth", sha256=None,
    url="https://github.com/richzhang/PerceptualSimilarity/raw/master/lpips/weights/v0.1/alex.pth",
    license="BSD-2-Clause", description="LPIPS v0.1 linear heads for the AlexNet trunk (lin0..lin4)"))
LPIPS_VGG_LIN = register(WeightSpec(
    name="lpips_vgg_lin", filename="lpips/v0.1/vgg.pth", sha256=None,
    url="https://github.com/richzhang/PerceptualSimilarity/raw/master/lpips/weights/v0.1/vgg.pth",
    license="BSD-2-Clause", description="LPIPS v0.1 linear heads for the VGG16 trunk (lin0..lin4)"))
TORCHVISION_ALEXNET = register(WeightSpec(
    name="torchvision_alexnet", filename="torchvision/alexnet-owt-7be5be79.pth", sha256="7be5be79",
    url="https://download.pytorch.org/models/alexnet-owt-7be5be79.pth",
    license="BSD-3-Clause (torchvision)", description="ImageNet AlexNet trunk used by LPIPS-alex"))
TORCHVISION_VGG16 = register(WeightSpec(
    name="torchvision_vgg16", filename="torchvision/vgg16-397923af.pth", sha256="397923af",
    url="https://download.pytorch.org/models/vgg16-397923af.pth",
    license="BSD-3-Clause (torchvision)", description="ImageNet VGG16 trunk used by LPIPS-vgg"))
INCEPTION_FID = register(WeightSpec(
    name="inception_fid", filename="inception-2015-12-05.pt", sha256=None,
    url="https://nvlabs-fi-cdn.nvidia.com/stylegan2-ada-pytorch/pretrained/metrics/inception-2015-12-05.pt",
    license="Apache-2.0 (TF Inception 2015-12-05 graph, TorchScript port by NVIDIA)",
    description="Inception-v3 pool3 (2048-d) TorchScript detector for FID; uint8 NCHW input, resizes to 299"))
I3D_FVD = register(WeightSpec(
    name="i3d_torchscript", filename="i3d_torchscript.pt", sha256=None,
    url="https://www.dropbox.com/s/ge9e5ujwgetktms/i3d_torchscript.pt?dl=1",
    license="Apache-2.0 (Kinetics-400 I3D from tf.hub, TorchScript port by the StyleGAN-V authors)",
    description="I3D (400-d logits) TorchScript detector for FVD, StyleGAN-V protocol"))
DREAMSIM_ENSEMBLE = register(WeightSpec(
    name="dreamsim_ensemble", filename="dreamsim", sha256=None,
    url="https://github.com/ssundaram21/dreamsim/releases/download/v0.1.0/dreamsim_checkpoint.zip",
    license="MIT", description="DreamSim ensemble (DINO + CLIP + OpenCLIP ViT-B/16 with LoRA), unpacked",
    members=("dino_vitb16_pretrain.pth", "clip_vitb16_pretrain.pth.tar", "open_clip_vitb16_pretrain.pth.tar",
             "dino_vitb16_lora", "clip_vitb16_lora", "open_clip_vitb16_lora")))
