"""A differentiable soft point-splat renderer in torch (CPU or any device).

Every model point stands for a patch of surface of area ``area`` (m^2). Its projected area in
pixels, ``area * fx * fy * r / z^3 * max(0, -cos(normal, view ray))``, is spread over the pixels around its
projection with a normalised Gaussian footprint (sigma ``sigma_px``, window ``2 * window + 1``).
Summing the contributions gives each pixel's *covered area fraction*, clamped to 1: the soft
mask ``A``. Because the footprint conserves area, a uniformly covered surface reads 1 inside and
exactly 0.5 on a straight silhouette edge whatever the point density, so the soft mask's 0.5
level sits where a pixel-centre rasteriser puts the edge. (A footprint with a fixed peak
opacity composited over a dense sampling instead grows the silhouette by its tails and biases a
fitted scale low; measured ~5 % at 160x120.)

Depth and colour are the contribution-weighted means of the fragments of a pixel, with weights
``exp(-(z - z_front) / depth_temperature)`` so that the front surface wins where two layers
overlap (``z_front`` is the pixel's nearest fragment, not differentiated through):

- ``A`` (H, W) in [0, 1], ``D`` (H, W) meters, ``C`` (H, W, 3) in [0, 1];

all differentiable with respect to the point positions (hence to a pose) and colours. This is
not gsplat (CUDA, anisotropic Gaussians with learned opacities); it is the isotropic point
version that runs at CPU-friendly sizes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from contactflow.core.camera import Camera


@dataclass
class SplatImage:
    """What the renderer returns (torch tensors on the points' device).

    Attributes:
        alpha: (H, W) covered area fraction (soft mask) in [0, 1].
        depth: (H, W) depth, meters (0 where nothing is drawn).
        rgb: (H, W, 3) colour in [0, 1] (0 where nothing is drawn).
        coverage: (H, W) unclamped summed area fraction.
    """

    alpha: torch.Tensor
    depth: torch.Tensor
    rgb: torch.Tensor
    coverage: torch.Tensor


def render_point_splats(points_cam: torch.Tensor, colors: torch.Tensor, camera: Camera, area,
                        normals_cam: torch.Tensor | None = None, sigma_px: float = 0.6, window: int = 2,
                        depth_temperature: float = 0.005, near: float = 0.02, two_sided: bool = False) -> SplatImage:
    """Render (N, 3) camera-frame points with (N, 3) colours into ``camera``'s image.

    Args:
        points_cam: (N, 3) points, meters, camera frame (OpenCV axes); may require grad.
        colors: (N, 3) RGB in [0, 1]; may require grad.
        camera: intrinsics and image size (pose unused).
        area: surface area each point stands for, m^2 (float or (N,) tensor).
        normals_cam: (N, 3) unit outward normals (camera frame) for the foreshortening
            ``max(0, -cos(normal, ray))`` (back-facing points draw nothing), or None (none).
        sigma_px: footprint standard deviation, pixels.
        window: half size of the pixel window evaluated around each projection.
        depth_temperature: front-surface preference of the depth/colour weights, meters.
        near: points closer than this are dropped, meters.
        two_sided: foreshorten by ``|cos|`` instead (for points already selected as visible, e.g.
            by the z-buffer, whose normals' signs are not trusted: mesh files disagree on winding).
    """
    dev, dt = points_cam.device, points_cam.dtype
    H, W = camera.height, camera.width
    z = points_cam[:, 2]
    keep = z > near
    p, c, z = points_cam[keep], colors[keep], z[keep]
    area = torch.as_tensor(area, dtype=dt, device=dev)
    area = area[keep] if area.ndim else area.expand(len(z))
    dist = torch.linalg.norm(p, dim=1)
    # solid angle dA cos / r^2 times the pixels per steradian off the axis, fx fy / cos^3(off-axis)
    proj_area = area * (camera.fx * camera.fy) * dist / z ** 3
    if normals_cam is not None:
        ray = p / dist[:, None]
        cos = (normals_cam[keep] * ray).sum(1)
        proj_area = proj_area * (cos.abs() if two_sided else (-cos).clamp(min=0.0))  # back faces draw nothing
    u = camera.fx * p[:, 0] / z + camera.cx
    v = camera.fy * p[:, 1] / z + camera.cy
    offs = torch.arange(-window, window + 1, device=dev)
    dy, dx = torch.meshgrid(offs, offs, indexing="ij")
    col = torch.floor(u.detach() + 0.5).long()[:, None] + dx.reshape(1, -1)
    row = torch.floor(v.detach() + 0.5).long()[:, None] + dy.reshape(1, -1)
    d2 = (col.to(dt) - u[:, None]) ** 2 + (row.to(dt) - v[:, None]) ** 2
    k = torch.exp(-0.5 * d2 / sigma_px ** 2)
    k = k / k.sum(1, keepdim=True)  # area-conserving footprint
    contrib = proj_area[:, None] * k
    valid = (col >= 0) & (col < W) & (row >= 0) & (row < H)
    pix = (row * W + col)[valid]
    point_idx = torch.arange(len(z), device=dev)[:, None].expand_as(col)[valid]
    cw = contrib[valid]
    zf = z[point_idx]
    z_front = torch.full((H * W,), float("inf"), dtype=dt, device=dev)
    z_front = z_front.scatter_reduce(0, pix, zf.detach(), reduce="amin")
    w = cw * torch.exp(-(zf - z_front[pix]) / depth_temperature)
    cov = torch.zeros(H * W, dtype=dt, device=dev).index_add(0, pix, cw)
    wsum = torch.zeros(H * W, dtype=dt, device=dev).index_add(0, pix, w)
    dsum = torch.zeros(H * W, dtype=dt, device=dev).index_add(0, pix, w * zf)
    csum = torch.zeros(H * W, 3, dtype=dt, device=dev).index_add(0, pix, w[:, None] * c[point_idx])
    drawn = wsum > 1e-9
    safe = wsum.clamp(min=1e-9)
    depth = torch.where(drawn, dsum / safe, torch.zeros_like(wsum))
    rgb = torch.where(drawn[:, None], csum / safe[:, None], torch.zeros_like(csum))
    return SplatImage(cov.clamp(max=1.0).reshape(H, W), depth.reshape(H, W), rgb.reshape(H, W, 3),
                      cov.reshape(H, W))


def point_areas(model, k: int = 8) -> np.ndarray:
    """(N,) surface area each model point stands for, m^2 at scale 1.

    Each point gets a share proportional to the squared distance to its ``k``-th nearest
    neighbour (the area of its neighbourhood per point): random samples clump, and equal shares
    would make the covered fraction noisy (a clump over-covers, a gap under-covers, and the
    clamp at 1 keeps only the losses: the fitted scale then comes out low, ~2 % at 8000 points
    measured). Mesh models: shares normalised to the total mesh area. Point models: to
    ``N * (median spacing)^2``.
    """
    p = np.asarray(model.points, np.float64)
    k = int(min(k, len(p) - 1))
    d, _ = cKDTree(p).query(p, k=[2, k + 1])
    share = d[:, 1] ** 2
    share = share / share.sum()
    if model.has_mesh:
        tri = model.vertices[model.faces]
        total = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    else:
        total = len(p) * float(np.median(d[:, 0])) ** 2
    return share * total
