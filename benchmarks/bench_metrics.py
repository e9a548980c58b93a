"""Metric throughput on the CPU (frames/s), at the paper protocol's 832x480 (quick: 416x240).

Baselines measured in the same run:

- PSNR / SSIM: scikit-image's ``peak_signal_noise_ratio`` / ``structural_similarity`` with the same
  settings (Gaussian window, sigma 1.5, population covariance) on the same frames, timed
  interleaved with ours (round-robin, best of N) so that both see the same load; the masked
  variants are compared with scikit-image's unmasked call (which cannot mask). Ours: the default
  CPU backend (numba when installed, else OpenCV) at 1 thread, the same at 2 threads (frames in
  parallel; scikit-image stays at 1), the OpenCV backend at 1 thread, and the torch backend (CUDA's
  code, on the CPU) for reference. Each note gives the load average of the (shared) machine.
- LPIPS: the full-size AlexNet (and, without --quick, VGG16) with *random* weights (the real
  weights are not on this machine; the cost is the same), against the bare trunk forward on both
  images, i.e. the floor that the LPIPS heads, normalization and upsampling add to.
- DreamSim, FID, FVD: the real networks (ViT-B ensemble, Inception, I3D) cannot be built here
  without their weights/architecture code, so these rows time the pipeline with the *tiny* random
  stand-ins of ``contactflow.metrics.features`` (wiring + preprocessing cost, not network cost),
  against PSNR on the same frames.
- Frechet distance: our eigenvalue form against the ``scipy.linalg.sqrtm`` form (StyleGAN-V's),
  at FID's 2048-d with N = 25 clips x 49 frames (quick: FVD's 400-d, N = 25).
"""

from __future__ import annotations

import os

import numpy as np
import scipy.linalg
import torch

from benchmarks import best_time, best_times, result
from contactflow.metrics.dreamsim import RandomEmbedder, dreamsim_frames
from contactflow.metrics.features import RandomImageEncoder, RandomVideoEncoder
from contactflow.metrics.fid import fid
from contactflow.metrics.frechet import frechet_distance, gaussian_stats
from contactflow.metrics.fvd import fvd
from contactflow.metrics.lpips import LPIPS, _to_unit, lpips_frames
from contactflow.metrics.masked import _backend, psnr_frames, ssim_frames


def _clips(T: int, H: int, W: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:H, :W]
    base = (128 + 90 * np.sin(xx / 17.0)[..., None] * np.cos(yy / 11.0)[..., None] + np.arange(3) * 10)
    gt = np.stack([np.roll(base, 3 * t, axis=1) for t in range(T)]).clip(0, 255).astype(np.uint8)
    pred = np.clip(gt.astype(np.int16) + rng.integers(-12, 13, gt.shape, dtype=np.int16), 0, 255).astype(np.uint8)
    agent = np.zeros((T, H, W), bool)
    agent[:, H // 4: H // 2, W // 3: W // 2] = True
    return pred, gt, ~agent


def _frechet_sqrtm(mu1, S1, mu2, S2) -> float:
    s, _ = scipy.linalg.sqrtm(S1 @ S2, disp=False)
    return float(np.real(np.sum((mu1 - mu2) ** 2) + np.trace(S1 + S2 - 2 * s)))


def _bench_lpips(net_name: str, pred, gt, valid, size: str) -> dict:
    net = LPIPS.random(net_name)
    n = len(pred)
    t_lpips = best_time(lambda: lpips_frames(pred, gt, valid, net, batch_size=n), repeats=2)

    def trunk_only():
        with torch.no_grad():
            net.trunk(_to_unit(pred, "cpu"))
            net.trunk(_to_unit(gt, "cpu"))

    t_trunk = best_time(trunk_only, repeats=2)
    return result(f"lpips_{net_name}_{size}", n / t_lpips, "frames/s", f"{net_name} trunk forward x2", n / t_trunk,
                  "full-size architecture, random weights, 1 thread")


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.1f}/{five:.1f}/{fifteen:.1f} on {os.cpu_count()} cores"


def _bench_pixel_metrics(pred, gt, valid, size: str, quick: bool) -> list[dict]:
    """PSNR and SSIM rows: ours (OpenCV at 1 and 2 threads, torch) against scikit-image, interleaved."""
    import cv2
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    cv2.setNumThreads(1)  # OpenCV's own pool: off; our threads= spreads frames over Python threads
    T = len(pred)

    def sk_ssim():
        return [structural_similarity(gt[t], pred[t], channel_axis=-1, data_range=255, gaussian_weights=True,
                                      sigma=1.5, use_sample_covariance=False) for t in range(T)]

    ref = np.array(sk_ssim())
    default = _backend("auto", torch.device("cpu"))
    diffs = {}
    for backend in dict.fromkeys([default, "opencv"]):  # also compiles numba's kernel before the timing
        ours = ssim_frames(pred, gt, threads=1, backend=backend)
        diffs[backend] = float(np.max(np.abs(ours - ref)))
        if diffs[backend] > 1e-6:
            raise AssertionError(f"SSIM ({backend}) differs from scikit-image by {diffs[backend]:.2e}")
    diff = f"max |ours - skimage| {diffs[default]:.1e}"
    ssim_fns = {"sk": sk_ssim,
                "1": lambda: ssim_frames(pred, gt, threads=1),
                "1m": lambda: ssim_frames(pred, gt, valid, threads=1),
                "2": lambda: ssim_frames(pred, gt, threads=2),
                "2m": lambda: ssim_frames(pred, gt, valid, threads=2),
                "cv": lambda: ssim_frames(pred, gt, threads=1, backend="opencv"),
                "cvm": lambda: ssim_frames(pred, gt, valid, threads=1, backend="opencv"),
                "torch": lambda: ssim_frames(pred, gt, backend="torch")}
    if quick:
        del ssim_fns["torch"]
    s = best_times(ssim_fns, repeats=3)
    p = best_times({"sk": lambda: [peak_signal_noise_ratio(gt[t], pred[t], data_range=255) for t in range(T)],
                    "u": lambda: psnr_frames(pred, gt), "m": lambda: psnr_frames(pred, gt, valid),
                    "np": lambda: psnr_frames(pred, gt, backend="torch")}, repeats=5)
    load = _load()
    base, base_u = "skimage ssim (gaussian)", "skimage ssim (unmasked)"
    rows = [
        result(f"psnr_{size}", T / p["u"], "frames/s", "skimage psnr", T / p["sk"], f"OpenCV (cv2.norm); {load}"),
        result(f"psnr_masked_{size}", T / p["m"], "frames/s", "skimage psnr (unmasked)", T / p["sk"],
               f"OpenCV (cv2.norm with the mask); {load}"),
        result(f"psnr_numpy_{size}", T / p["np"], "frames/s", "skimage psnr", T / p["sk"],
               "backend='torch' on the CPU = numpy, exact integer sums"),
        result(f"ssim_{size}", T / s["1"], "frames/s", base, T / s["sk"], f"{default}, 1 thread; {diff}; {load}"),
        result(f"ssim_masked_{size}", T / s["1m"], "frames/s", base_u, T / s["sk"],
               f"{default}, 1 thread, includes the 11x11 erosion of the valid mask; {load}"),
        result(f"ssim_2threads_{size}", T / s["2"], "frames/s", base, T / s["sk"],
               f"{default}, threads=2 (frames in parallel), scikit-image at 1 thread; {load}"),
        result(f"ssim_masked_2threads_{size}", T / s["2m"], "frames/s", base_u, T / s["sk"],
               f"{default}, threads=2; {load}"),
        result(f"ssim_opencv_{size}", T / s["cv"], "frames/s", base, T / s["sk"],
               f"backend='opencv', 1 thread; max |ours - skimage| {diffs['opencv']:.1e}"),
        result(f"ssim_opencv_masked_{size}", T / s["cvm"], "frames/s", base_u, T / s["sk"],
               "backend='opencv', 1 thread"),
    ]
    if "torch" in s:
        rows.append(result(f"ssim_torch_{size}", T / s["torch"], "frames/s", base, T / s["sk"],
                           "backend='torch' (the CUDA code) on the CPU, 1 torch thread, strips of 32 rows"))
    return rows


def run(quick: bool = False) -> list[dict]:
    torch.set_num_threads(1)

    H, W = (240, 416) if quick else (480, 832)
    T = 4 if quick else 8
    size = f"{W}x{H}"
    pred, gt, valid = _clips(T, H, W)

    def fps(seconds: float, frames: int = T) -> float:
        return frames / seconds

    out = _bench_pixel_metrics(pred, gt, valid, size, quick)
    t_psnr = best_time(lambda: psnr_frames(pred, gt))

    for net_name in ["alex"] if quick else ["alex", "vgg"]:
        n = 2 if net_name == "alex" else 1
        out.append(_bench_lpips(net_name, pred[:n], gt[:n], valid[:n], size))

    emb = RandomEmbedder()
    t_ds = best_time(lambda: dreamsim_frames(pred, gt, valid, emb))
    out.append(result(f"dreamsim_pipeline_{size}", fps(t_ds), "frames/s", "psnr (ours)", fps(t_psnr),
                      "tiny random embedder, not the ViT-B ensemble: preprocessing + wiring cost only"))
    clips_p, clips_g = [pred, pred[::-1]], [gt, gt[::-1]]
    t_fid = best_time(lambda: fid(clips_p, clips_g, RandomImageEncoder(dim=8)), repeats=2)
    out.append(result(f"fid_pipeline_{size}", fps(t_fid, 4 * T), "frames/s", "psnr (ours)", fps(t_psnr),
                      "tiny random image encoder, not Inception"))
    vp, vg = _clips(16, H // 2, W // 2, seed=1)[:2]
    t_fvd = best_time(lambda: fvd([vp, vp[::-1]], [vg, vg[::-1]], RandomVideoEncoder(dim=8)), repeats=2)
    out.append(result(f"fvd16_pipeline_{W // 2}x{H // 2}", fps(t_fvd, 64), "frames/s", "psnr (ours)", fps(t_psnr),
                      "tiny random video encoder, not I3D; baseline PSNR measured at the full size"))

    D, N = (400, 25) if quick else (2048, 25 * 49)
    rng = np.random.default_rng(0)
    fa, fb = rng.normal(size=(N, D)), rng.normal(size=(N, D)) + 0.1
    stats = gaussian_stats(fa) + gaussian_stats(fb)
    t_ours = best_time(lambda: frechet_distance(*stats), repeats=1)
    t_sqrtm = best_time(lambda: _frechet_sqrtm(*stats), repeats=1, warmup=0)
    ours, ref = frechet_distance(*stats), _frechet_sqrtm(*stats)
    out.append(result(f"frechet_{D}d_N{N}", t_ours, "s", "scipy sqrtm form", t_sqrtm,
                      f"values: ours {ours:.4f}, sqrtm {ref:.4f} (rank-deficient when N <= D)"))
    return out


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
