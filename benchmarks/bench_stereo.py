"""Stereo depth (``backends.depth.SGBMStereo``) on simulated stereo pairs with a known baseline.

Data: the DROID-layout fixture recorded from a real robosuite 1.4.1 scene
(tests/fixtures/upstream/robosuite/droid): ``<serial>-stereo.mp4`` of the ``agentview`` camera,
its right view rendered 0.12 m to the right (the ZED 2 baseline), 48 frames of 128x72, h264;
ground truth: the renderer's depth of the left view (``fixture_truth.npz``). Pixels farther than
3 m (the floor beyond the table, which the fixture's depth map reports up to its far plane) are
left out. Baseline: a constant depth equal to the true median (the best constant guess).
Per-frame medians give a 95% bootstrap interval (2,000 resamples of the 48 frames).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "upstream" / "robosuite" / "droid"


def measure() -> dict:
    from contactflow.backends.depth import SGBMStereo, add_stereo_depth
    from contactflow.data.readers import open_dataset
    from contactflow.data.readers.droid import DroidConfig

    truth = np.load(ROOT / "fixture_truth.npz")
    ep = open_dataset(ROOT, config=DroidConfig(intrinsics_size=(128, 72))).load_episode(0)
    add_stereo_depth(ep, SGBMStereo(max_disparity=32, block_size=5), cameras=["exterior_1_left"])
    est = ep.cameras["exterior_1_left"].depth.read_all().astype(np.float64)
    gt = truth["depth_ext1_left"].astype(np.float64)
    near = gt < 3.0
    valid = np.isfinite(est) & near
    per_frame = np.array([np.median(np.abs(est[t] - gt[t])[valid[t]]) for t in range(len(gt))])
    const = np.array([np.median(np.abs(gt[t][near[t]] - np.median(gt[near]))) for t in range(len(gt))])
    rng = np.random.default_rng(0)
    boot = [np.median(per_frame[rng.integers(0, len(per_frame), len(per_frame))]) for _ in range(2000)]
    err = np.abs(est - gt)[valid]
    return {"median_abs_err_m": float(np.median(per_frame)), "ci95": [float(np.percentile(boot, 2.5)),
                                                                        float(np.percentile(boot, 97.5))],
            "constant_median_abs_err_m": float(np.median(const)), "coverage": float(valid.sum() / near.sum()),
            "within_5cm": float((err < 0.05).mean()), "frames": int(len(gt)),
            "baseline_m": ep.metadata["depth"]["exterior_1_left"]["baseline_m"]}


def run(quick: bool = False) -> list[dict]:
    m = measure()
    note = (f"N={m['frames']} frames 128x72, 95% CI [{m['ci95'][0]:.4f}, {m['ci95'][1]:.4f}] m, coverage "
            f"{m['coverage']:.2f} of pixels < 3 m, {m['within_5cm']:.2f} of them within 5 cm")
    return [{"name": "sgbm_depth_median_abs_error", "value": m["median_abs_err_m"], "unit": "m",
             "baseline": "constant median depth", "baseline_value": m["constant_median_abs_err_m"],
             "ratio": m["median_abs_err_m"] / m["constant_median_abs_err_m"], "note": note}]
