"""MANO hand model: linear blend skinning in torch (differentiable), loading, finger parts.

The layer follows the MANO paper / ``smplx.MANO``: shape blendshapes ``shapedirs @ betas`` give
the rest shape, the joint regressor gives its 16 joints, pose blendshapes
``posedirs @ (R[1:] - I)`` correct the rest shape for the pose, and linear blend skinning along
the kinematic tree poses it. The pose is axis-angle, 48 values = 3 global orientation (about the
wrist joint) + 15 joints x 3; ``flat_hand_mean=False`` adds the model's mean hand pose
``hands_mean`` to the 45 finger values (MANO's default), ``flat_hand_mean=True`` does not (TACO,
OakInk2, HaMeR). With ``use_pca=True`` the finger pose is given as ``num_pca_comps`` PCA
coefficients on ``hands_components``. The translation is added to the posed (uncentered) model,
as in smplx and manopth. Units are those of the model (the official one is in meters).

Keypoints: the 16 skeleton joints plus 5 fingertip vertices give 21 keypoints in OpenPose order
(wrist, thumb 1-4, index 1-4, middle 1-4, ring 1-4, pinky 1-4). The official model's fingertip
vertex ids are thumb 744, index 320, middle 443, ring 554, pinky 671 (the ids used by smplx's
vertex_ids, HaMeR and HOT3D; checked against several public repositories).

The official ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` need registration at
https://mano.is.tue.mpg.de (download "Models & Code", ``mano_v1_2/models/``); put them in
``$CONTACTFLOW_MANO_DIR`` (or pass a directory). They are chumpy pickles, read here without
chumpy (see :mod:`.safe_pickle`). An ``.npz`` export with the same keys is accepted too.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from contactflow.core.errors import FileFormatError, MissingWeightsError, ValidationError
from contactflow.core.validate import check_array
from contactflow.data.safe_pickle import load_pickle

NUM_JOINTS = 16
NUM_BETAS = 10
MANO_PARENTS = np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14], np.int64)
"""Kinematic tree of MANO: 0 wrist; 1-3 index, 4-6 middle, 7-9 pinky, 10-12 ring, 13-15 thumb."""

JOINT_FINGER = ("palm", "index", "index", "index", "middle", "middle", "middle", "pinky", "pinky",
                "pinky", "ring", "ring", "ring", "thumb", "thumb", "thumb")
"""Finger of each MANO joint (the wrist/root joint is the palm)."""

FINGERS = ("thumb", "index", "middle", "ring", "pinky", "palm")
OFFICIAL_FINGERTIP_VERTEX_IDS = np.array([744, 320, 443, 554, 671], np.int64)
"""Fingertip vertices of the official 778-vertex MANO mesh: thumb, index, middle, ring, pinky."""

MANO_TO_OPENPOSE = np.array([0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20], np.int64)
"""Index into ``[16 joints, 5 tips (thumb..pinky)]`` giving the 21 keypoints in OpenPose order."""

OPENPOSE_FINGER = ("palm",) + tuple(f for f in ("thumb", "index", "middle", "ring", "pinky") for _ in range(4))
"""Finger of each of the 21 OpenPose keypoints."""

MANO_DIR_ENV = "CONTACTFLOW_MANO_DIR"
MANO_SOURCE = "https://mano.is.tue.mpg.de (register, download 'Models & Code', use mano_v1_2/models/)"


@dataclass(frozen=True)
class ManoModel:
    """The arrays of a MANO(-like) model, numpy, model units (meters for the official model).

    Attributes:
        v_template: (V, 3) rest vertices.
        shapedirs: (V, 3, S) shape blendshapes.
        posedirs: (V, 3, 9 * (J - 1)) pose blendshapes.
        J_regressor: (J, V) joint regressor (rows sum to 1).
        weights: (V, J) skinning weights (rows sum to 1).
        faces: (F, 3) int triangle indices.
        parents: (J,) parent of each joint, -1 for the root.
        fingertip_vertex_ids: (5,) vertex of each fingertip, thumb .. pinky.
        hands_components: (45, 45) PCA basis of the finger pose (rows are components), or None.
        hands_mean: (45,) mean finger pose (axis-angle), zeros if unknown.
        side: ``"right"`` or ``"left"``.
        name: where the model came from (file path or ``"synthetic"``).
    """

    v_template: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    J_regressor: np.ndarray
    weights: np.ndarray
    faces: np.ndarray
    parents: np.ndarray = field(default_factory=lambda: MANO_PARENTS.copy())
    fingertip_vertex_ids: np.ndarray = field(default_factory=lambda: OFFICIAL_FINGERTIP_VERTEX_IDS.copy())
    hands_components: np.ndarray | None = None
    hands_mean: np.ndarray | None = None
    side: str = "right"
    name: str = "mano"

    def __post_init__(self):
        src = self.name
        v = check_array("v_template", self.v_template, (None, 3), source=src).astype(np.float64)
        V = v.shape[0]
        parents = check_array("parents", self.parents, (None,), source=src).astype(np.int64)
        J = parents.shape[0]
        if parents[0] != -1 or np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, J)):
            raise ValidationError("parents", "root -1 first and each parent before its child", str(parents), src)
        sd = check_array("shapedirs", self.shapedirs, (V, 3, None), source=src).astype(np.float64)
        pd = check_array("posedirs", self.posedirs, (V, 3, 9 * (J - 1)), source=src).astype(np.float64)
        jr = check_array("J_regressor", self.J_regressor, (J, V), source=src).astype(np.float64)
        w = check_array("weights", self.weights, (V, J), source=src).astype(np.float64)
        f = check_array("faces", self.faces, (None, 3), source=src).astype(np.int64)
        if f.size and (f.min() < 0 or f.max() >= V):
            raise ValidationError("faces", f"vertex indices in [0, {V})", f"range [{f.min()}, {f.max()}]", src)
        tips = check_array("fingertip_vertex_ids", self.fingertip_vertex_ids, (5,), source=src).astype(np.int64)
        if tips.min() < 0 or tips.max() >= V:
            raise ValidationError("fingertip_vertex_ids", f"vertex indices in [0, {V})", str(tips), src)
        nf = 3 * (J - 1)
        hc = None if self.hands_components is None else check_array(
            "hands_components", self.hands_components, (None, nf), source=src).astype(np.float64)
        hm = np.zeros(nf) if self.hands_mean is None else check_array(
            "hands_mean", np.ravel(self.hands_mean), (nf,), source=src).astype(np.float64)
        if self.side not in ("right", "left"):
            raise ValidationError("side", "'right' or 'left'", repr(self.side), src)
        for name, value in (("v_template", v), ("shapedirs", sd), ("posedirs", pd), ("J_regressor", jr),
                            ("weights", w), ("faces", f), ("parents", parents), ("fingertip_vertex_ids", tips),
                            ("hands_components", hc), ("hands_mean", hm)):
            object.__setattr__(self, name, value)

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    @property
    def num_joints(self) -> int:
        return int(self.parents.shape[0])

    @property
    def num_betas(self) -> int:
        return int(self.shapedirs.shape[2])

    def vertex_fingers(self) -> np.ndarray:
        """(V,) index into :data:`FINGERS` of each vertex: the finger whose joints skin it most.

        The skinning weights are summed per finger (the wrist joint counts as ``palm``) and the
        largest sum wins; this is the vertex -> finger segmentation behind agent labels.
        """
        if self.num_joints != NUM_JOINTS:
            raise ValidationError("parents", f"{NUM_JOINTS} MANO joints", f"{self.num_joints}", self.name)
        per_finger = np.zeros((self.num_vertices, len(FINGERS)))
        for j in range(self.num_joints):
            per_finger[:, FINGERS.index(JOINT_FINGER[j])] += self.weights[:, j]
        return per_finger.argmax(1)

    def save_npz(self, path: str | Path) -> Path:
        """Write the model as an ``.npz`` (keys as in the official pickle) that :func:`load_mano` reads."""
        path = Path(path)
        kintree = np.stack([self.parents, np.arange(self.num_joints)])
        arrays = dict(v_template=self.v_template, shapedirs=self.shapedirs, posedirs=self.posedirs,
                      J_regressor=self.J_regressor, weights=self.weights, f=self.faces, kintree_table=kintree,
                      fingertip_vertex_ids=self.fingertip_vertex_ids, hands_mean=self.hands_mean,
                      side=np.array(self.side))
        if self.hands_components is not None:
            arrays["hands_components"] = self.hands_components
        np.savez(path, **arrays)
        return path

    def mirrored(self) -> ManoModel:
        """The model reflected through x = 0 (right <-> left), for synthetic left hands.

        Rotations mirror as ``R -> M R M`` with ``M = diag(-1, 1, 1)``, i.e. axis-angle
        ``(x, y, z) -> (x, -y, -z)``; pose blendshapes are re-expressed accordingly.
        """
        M = np.diag([-1.0, 1.0, 1.0])
        sd = self.shapedirs.copy()
        sd[:, 0] *= -1
        # posedirs act on vec(R - I); mirrored R' - I = M (R - I) M, so P'(vec(R'-I)) = M P(vec(R-I)).
        Jm1 = self.num_joints - 1
        pd = self.posedirs.reshape(self.num_vertices, 3, Jm1, 3, 3).copy()
        m = np.array([-1.0, 1.0, 1.0])
        pd = pd * m[None, None, None, :, None] * m[None, None, None, None, :]
        pd[:, 0] *= -1
        v = self.v_template @ M
        return replace(self, v_template=v, shapedirs=sd, posedirs=pd.reshape(self.num_vertices, 3, -1),
                       faces=self.faces[:, ::-1].copy(), side="left" if self.side == "right" else "right",
                       name=f"{self.name} (mirrored)")


def _model_from_dict(d: dict, source: str, side: str) -> ManoModel:
    def get(key, required=True):
        if key not in d:
            if required:
                raise FileFormatError(source, f"MANO model without '{key}' (keys: {sorted(d)})")
            return None
        return np.asarray(d[key])

    kintree = get("kintree_table")
    parents = kintree[0].astype(np.int64).copy()
    parents[0] = -1  # the official file stores 2**32 - 1 for the root
    tips = get("fingertip_vertex_ids", required=False)
    v = get("v_template")
    if tips is None:
        if v.shape[0] != 778:
            raise FileFormatError(source, f"{v.shape[0]} vertices and no 'fingertip_vertex_ids': the official "
                                  "fingertip ids only apply to the 778-vertex mesh")
        tips = OFFICIAL_FINGERTIP_VERTEX_IDS
    side_in = get("side", required=False)
    try:
        return ManoModel(
            v_template=v, shapedirs=get("shapedirs"), posedirs=get("posedirs"), J_regressor=get("J_regressor"),
            weights=get("weights"), faces=get("f"), parents=parents, fingertip_vertex_ids=tips,
            hands_components=get("hands_components", required=False), hands_mean=get("hands_mean", required=False),
            side=str(side_in) if side_in is not None else side, name=source,
        )
    except ValidationError as exc:
        raise FileFormatError(source, f"not a valid MANO model: {exc}") from exc


def load_mano(side: str = "right", model_dir: str | Path | None = None) -> ManoModel:
    """Load the MANO model of one hand.

    Looks for ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` (or ``.npz`` exports of the same name, or
    ``mano_right.npz``) in ``model_dir``, default ``$CONTACTFLOW_MANO_DIR``; also accepts a path
    to the file itself.

    Raises:
        MissingWeightsError: no model file is there (registration at mano.is.tue.mpg.de needed).
        FileFormatError: the file is not a MANO model.
    """
    if side not in ("right", "left"):
        raise ValidationError("side", "'right' or 'left'", repr(side))
    base = model_dir if model_dir is not None else os.environ.get(MANO_DIR_ENV)
    stem = f"MANO_{side.upper()}"
    if base is None:
        raise MissingWeightsError("MANO", f"${MANO_DIR_ENV}/{stem}.pkl", MANO_SOURCE,
                                  hint=f"set {MANO_DIR_ENV} to the folder holding {stem}.pkl")
    base = Path(base)
    candidates = [base] if base.is_file() else [base / f"{stem}.pkl", base / f"{stem}.npz",
                                                 base / f"mano_{side}.npz", base / "models" / f"{stem}.pkl"]
    for path in candidates:
        if path.is_file():
            if path.suffix == ".npz":
                with np.load(path, allow_pickle=False) as z:
                    d = {k: z[k] for k in z.files}
            else:
                d = load_pickle(path)
                if not isinstance(d, dict):
                    raise FileFormatError(path, f"expected a dict of arrays, found {type(d).__name__}")
            return _model_from_dict(d, str(path), side)
    raise MissingWeightsError("MANO", base / f"{stem}.pkl", MANO_SOURCE,
                              hint=f"looked for {', '.join(str(c.name) for c in candidates)}")


def left_shapedirs_bug(left: ManoModel, right: ManoModel) -> bool:
    """Whether ``left`` has the known sign bug of the official ``MANO_LEFT.pkl``.

    Its shape blendshapes' x components equal the right hand's instead of being mirrored
    (smplx issue #48); detected, as in InterHand2.6M/ARCTIC code, by the x components of left
    and right being (almost) equal.
    """
    return float(np.abs(left.shapedirs[:, 0, :] - right.shapedirs[:, 0, :]).sum()) < 1.0


def with_fixed_left_shapedirs(left: ManoModel) -> ManoModel:
    """``left`` with the x components of its shape blendshapes negated (manotorch does this always)."""
    sd = left.shapedirs.copy()
    sd[:, 0, :] *= -1
    return replace(left, shapedirs=sd, name=f"{left.name} (shapedirs x fixed)")


# ---------------------------------------------------------------------------- synthetic model
def synthetic_mano_model(seed: int = 0, verts_per_ring: int = 4, side: str = "right",
                         bone_length: float = 0.025, blend_scale: float = 0.002) -> ManoModel:
    """A tiny MANO-like model with the MANO kinematic tree, for tests and benchmarks.

    NOT the MANO model: a procedural hand in meters. The wrist joint is at the origin, the four
    long fingers start at x = 0.02 (y = 0.03, 0.01, -0.01, -0.03 for index, middle, ring, pinky)
    and point along +x with three bones of ``bone_length`` each, so with a flat pose all four
    tips lie on the plane x = 0.02 + 3 * bone_length; the thumb starts at (0.0, -0.045) with
    bones 0.75 times as long. Each bone carries a ring of ``verts_per_ring`` vertices (radius
    6 mm) at its middle, a knuckle ring (skinned to the wrist) sits half a bone before each
    finger, every finger ends in one fingertip vertex. The joint regressor averages the two rings
    around each joint (exact at rest), skinning weights are the bone's joint blended 20 % with
    its parent, shape and pose blendshapes are random (``blend_scale`` meters).
    """
    if verts_per_ring < 3:
        raise ValidationError("verts_per_ring", "at least 3", str(verts_per_ring))
    rng = np.random.default_rng(seed)
    roots = {"index": (0.02, 0.03), "middle": (0.02, 0.01), "pinky": (0.02, -0.03), "ring": (0.02, -0.01),
             "thumb": (0.0, -0.045)}
    chain_fingers = ("index", "middle", "pinky", "ring", "thumb")  # MANO joint order of the chains
    radius = 0.006
    verts: list[np.ndarray] = []
    weights: list[np.ndarray] = []
    faces: list[list[int]] = []
    tips: dict[str, int] = {}

    def ring(center, joint_weights):
        start = len(verts)
        for r in range(verts_per_ring):
            ang = 2 * np.pi * r / verts_per_ring
            verts.append(np.asarray(center, float) + radius * np.array([0.0, np.cos(ang), np.sin(ang)]))
            weights.append(joint_weights.copy())
        return start

    def tube(a, b):
        for r in range(verts_per_ring):
            r2 = (r + 1) % verts_per_ring
            faces.extend([[a + r, b + r, b + r2], [a + r, b + r2, a + r2]])

    rings = np.zeros(NUM_JOINTS, np.int64)
    knuckles = {}
    for c, finger in enumerate(chain_fingers):
        x0, y0 = roots[finger]
        L = bone_length * (0.75 if finger == "thumb" else 1.0)
        w0 = np.eye(NUM_JOINTS)[0]
        knuckles[finger] = ring([x0 - L / 2, y0, 0.0], w0)
        prev = knuckles[finger]
        for k in range(3):
            j = 1 + 3 * c + k
            w = 0.8 * np.eye(NUM_JOINTS)[j] + 0.2 * np.eye(NUM_JOINTS)[MANO_PARENTS[j]]
            rings[j] = ring([x0 + (k + 0.5) * L, y0, 0.0], w)
            tube(prev, rings[j])
            prev = rings[j]
        tips[finger] = len(verts)
        verts.append(np.array([x0 + 3 * L, y0, 0.0]))
        weights.append(np.eye(NUM_JOINTS)[3 + 3 * c])
        for r in range(verts_per_ring):
            faces.append([prev + r, tips[finger], prev + (r + 1) % verts_per_ring])
    # palm: a quad strip between the knuckle rings of neighbouring fingers and a wrist vertex
    wrist = len(verts)
    verts.append(np.zeros(3))
    weights.append(np.eye(NUM_JOINTS)[0])
    order = ("index", "middle", "ring", "pinky", "thumb")
    for fa, fb in zip(order[:-1], order[1:]):
        a, b = knuckles[fa], knuckles[fb]
        faces.extend([[wrist, a, b], [wrist, a + verts_per_ring // 2, b + verts_per_ring // 2]])
    V = len(verts)
    verts_arr = np.asarray(verts)
    jr = np.zeros((NUM_JOINTS, V))
    jr[0, wrist] = 1.0
    for c, finger in enumerate(chain_fingers):
        prev = knuckles[finger]
        for k in range(3):
            j = 1 + 3 * c + k
            jr[j, prev:prev + verts_per_ring] = 0.5 / verts_per_ring
            jr[j, rings[j]:rings[j] + verts_per_ring] += 0.5 / verts_per_ring
            prev = rings[j]
    shapedirs = rng.normal(0, blend_scale, (V, 3, NUM_BETAS))
    posedirs = rng.normal(0, blend_scale * 0.25, (V, 3, 9 * (NUM_JOINTS - 1)))
    tip_ids = np.array([tips[f] for f in ("thumb", "index", "middle", "ring", "pinky")])
    comps = np.linalg.qr(rng.normal(size=(45, 45)))[0].T
    model = ManoModel(verts_arr, shapedirs, posedirs, jr, np.asarray(weights), np.asarray(faces, np.int64),
                      MANO_PARENTS.copy(), tip_ids, comps, rng.normal(0, 0.1, 45), "right",
                      f"synthetic(seed={seed})")
    return model.mirrored() if side == "left" else model


# ---------------------------------------------------------------------------- the layer
def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues: (..., 3) axis-angle (radians) -> (..., 3, 3), differentiable at zero."""
    angle = torch.linalg.norm(rotvec + 1e-12, dim=-1, keepdim=True)
    axis = rotvec / angle
    c, s = torch.cos(angle)[..., None], torch.sin(angle)[..., None]
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(rotvec.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(K)
    return eye + s * K + (1 - c) * (K @ K)


@dataclass
class ManoOutput:
    """Output of :class:`ManoLayer` (torch tensors, model units, batch first).

    Attributes:
        vertices: (B, V, 3) posed vertices.
        joints: (B, 16, 3) posed skeleton joints (MANO order).
        keypoints: (B, 21, 3) joints + fingertips in OpenPose order.
        transforms: (B, 16, 4, 4) world transform of each joint (rest joint -> posed).
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    keypoints: torch.Tensor
    transforms: torch.Tensor


class ManoLayer(torch.nn.Module):
    """Differentiable MANO forward pass (linear blend skinning), see the module docstring.

    Args:
        model: the model arrays.
        flat_hand_mean: if False, add ``model.hands_mean`` to the finger pose (MANO default).
        use_pca: if True, the finger pose is ``num_pca_comps`` PCA coefficients.
        num_pca_comps: number of PCA components used when ``use_pca``.
        dtype: float dtype of the buffers (float64 default: fitting is numerically gentler).
    """

    def __init__(self, model: ManoModel, flat_hand_mean: bool = True, use_pca: bool = False,
                 num_pca_comps: int = 45, dtype: torch.dtype = torch.float64):
        super().__init__()
        self.model = model
        self.flat_hand_mean = bool(flat_hand_mean)
        self.use_pca = bool(use_pca)
        nf = 3 * (model.num_joints - 1)
        if use_pca:
            if model.hands_components is None:
                raise ValidationError("model.hands_components", "a PCA basis for use_pca=True", "None", model.name)
            if not 1 <= num_pca_comps <= model.hands_components.shape[0]:
                raise ValidationError("num_pca_comps", f"1..{model.hands_components.shape[0]}", str(num_pca_comps))
        self.num_pca_comps = int(num_pca_comps)
        t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)  # noqa: E731
        V = model.num_vertices
        self.register_buffer("v_template", t(model.v_template))
        self.register_buffer("shapedirs", t(model.shapedirs))
        self.register_buffer("posedirs", t(model.posedirs.reshape(V * 3, -1).T))  # (9(J-1), 3V)
        self.register_buffer("J_regressor", t(model.J_regressor))
        self.register_buffer("lbs_weights", t(model.weights))
        self.register_buffer("hands_mean", t(model.hands_mean if not flat_hand_mean else np.zeros(nf)))
        comps = model.hands_components if model.hands_components is not None else np.eye(nf)
        self.register_buffer("hands_components", t(comps[: self.num_pca_comps] if use_pca else comps))
        self.register_buffer("tips", torch.as_tensor(model.fingertip_vertex_ids, dtype=torch.long))
        self.register_buffer("openpose", torch.as_tensor(MANO_TO_OPENPOSE, dtype=torch.long))
        self.parents = [int(p) for p in model.parents]

    @property
    def pose_dim(self) -> int:
        """Length of the pose vector: 3 + 45 (axis-angle) or 3 + num_pca_comps."""
        return 3 + (self.num_pca_comps if self.use_pca else 3 * (self.model.num_joints - 1))

    def full_pose(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, pose_dim) -> (B, 3J) axis-angle including the mean pose (if not flat)."""
        finger = pose[:, 3:] @ self.hands_components if self.use_pca else pose[:, 3:]
        return torch.cat([pose[:, :3], finger + self.hands_mean], dim=1)

    def forward(self, pose: torch.Tensor | np.ndarray, betas: torch.Tensor | np.ndarray | None = None,
                trans: torch.Tensor | np.ndarray | None = None) -> ManoOutput:
        """Pose the hand.

        Args:
            pose: (B, pose_dim) or (pose_dim,) axis-angle (or PCA) pose, radians.
            betas: (B, S), (S,) or None (zeros) shape coefficients; fewer than S are zero-padded.
            trans: (B, 3), (3,) or None translation, model units.
        """
        dt, dev = self.v_template.dtype, self.v_template.device
        pose = torch.as_tensor(pose, dtype=dt, device=dev)
        pose = pose[None] if pose.ndim == 1 else pose
        if pose.ndim != 2 or pose.shape[1] != self.pose_dim:
            raise ValidationError("pose", f"shape (B, {self.pose_dim})", f"shape {tuple(pose.shape)}")
        B = pose.shape[0]
        S = self.shapedirs.shape[2]
        if betas is None:
            betas = torch.zeros(B, S, dtype=dt, device=dev)
        betas = torch.as_tensor(betas, dtype=dt, device=dev)
        betas = betas[None] if betas.ndim == 1 else betas
        if betas.shape[1] > S:
            raise ValidationError("betas", f"at most {S} coefficients", f"{betas.shape[1]}")
        if betas.shape[1] < S:
            betas = torch.cat([betas, betas.new_zeros(betas.shape[0], S - betas.shape[1])], 1)
        betas = betas.expand(B, S)
        trans = torch.zeros(B, 3, dtype=dt, device=dev) if trans is None else \
            torch.as_tensor(trans, dtype=dt, device=dev)
        trans = (trans[None] if trans.ndim == 1 else trans).expand(B, 3)

        J = len(self.parents)
        v_shaped = self.v_template + torch.einsum("vcs,bs->bvc", self.shapedirs, betas)  # (B, V, 3)
        joints_rest = torch.einsum("jv,bvc->bjc", self.J_regressor, v_shaped)  # (B, J, 3)
        rot = axis_angle_to_matrix(self.full_pose(pose).reshape(B, J, 3))  # (B, J, 3, 3)
        eye = torch.eye(3, dtype=dt, device=dev)
        pose_feature = (rot[:, 1:] - eye).reshape(B, -1)
        v_posed = v_shaped + (pose_feature @ self.posedirs).reshape(B, -1, 3)

        # rigid transforms along the kinematic tree
        rel = joints_rest.clone()
        rel[:, 1:] = joints_rest[:, 1:] - joints_rest[:, self.parents[1:]]
        local = torch.cat([torch.cat([rot, rel[..., None]], -1),
                           torch.tensor([0, 0, 0, 1.0], dtype=dt, device=dev).expand(B, J, 1, 4)], -2)
        chain = [local[:, 0]]
        for j in range(1, J):
            chain.append(chain[self.parents[j]] @ local[:, j])
        G = torch.stack(chain, 1)  # (B, J, 4, 4) rest-joint-frame -> world
        joints = G[:, :, :3, 3]
        # A_j maps rest-pose points to posed points: G_j with the rest joint position removed
        A = G.clone()
        A[:, :, :3, 3] = joints - (G[:, :, :3, :3] @ joints_rest[..., None])[..., 0]
        Tv = torch.einsum("vj,bjrc->bvrc", self.lbs_weights, A)  # (B, V, 4, 4)
        verts = (Tv[:, :, :3, :3] @ v_posed[..., None])[..., 0] + Tv[:, :, :3, 3]
        verts = verts + trans[:, None]
        joints = joints + trans[:, None]
        tips = verts[:, self.tips]
        keypoints = torch.cat([joints, tips], 1)[:, self.openpose]
        A_out = A.clone()
        A_out[:, :, :3, 3] = A_out[:, :, :3, 3] + trans[:, None]
        return ManoOutput(verts, joints, keypoints, A_out)

    def numpy(self, pose, betas=None, trans=None) -> dict:
        """Forward without gradients, returning numpy ``vertices``, ``joints``, ``keypoints``."""
        with torch.no_grad():
            out = self.forward(pose, betas, trans)
        return {"vertices": out.vertices.cpu().numpy(), "joints": out.joints.cpu().numpy(),
                "keypoints": out.keypoints.cpu().numpy()}
