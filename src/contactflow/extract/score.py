"""Scoring extracted contact flow against a dense ground-truth contact patch, and the
embodiment-invariance distance between two flows in the object frame.

Per frame, a predicted point is a true positive at threshold tau when a ground-truth point of
the same frame lies within tau; a ground-truth point is recalled when a predicted point lies
within tau. Counts are pooled over frames (a frame with points on one side only contributes
false positives or misses). Onset/release are the first/last frames with any point; their
errors are predicted minus ground truth, in frames. The displacement error compares each
predicted point's displacement with the displacement of its nearest ground-truth point (among
predicted points within the first threshold), in millimeters per frame step.

Strict additions: the per-frame symmetric Chamfer distance (mean of the two directed mean
nearest-neighbour distances, mm) over frames where both sides have points; contact-frame
detection precision/recall (a frame "has contact" when it has any point); ``score_missed`` for
an episode that produced no output (skipped, rejected, failed): all of its ground truth counts
as misses; and 95% bootstrap confidence intervals over episodes (``aggregate_scores``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.core.transforms import invert, transform_points

DEFAULT_THRESHOLDS = (0.01, 0.005)


def threshold_key(meters: float) -> str:
    """``0.01 -> "1cm"``, ``0.005 -> "5mm"``, ``0.0025 -> "2.5mm"``."""
    mm = meters * 1000
    if abs(mm / 10 - round(mm / 10)) < 1e-9 and mm >= 10:
        return f"{int(round(mm / 10))}cm"
    return f"{mm:g}mm"


def _world(flow: ContactFlow) -> ContactFlow:
    return flow if flow.coordinate_frame == "world" else flow.to_world()


def contact_counts(pred: ContactFlow, gt: ContactFlow, thresholds=DEFAULT_THRESHOLDS) -> dict:
    """Pooled true/false positive counts per threshold, plus displacement errors (raw sums)."""
    if pred.num_frames != gt.num_frames:
        raise ValidationError("pred.num_frames", f"{gt.num_frames} (as the ground truth)", str(pred.num_frames))
    p, g = _world(pred), _world(gt)
    out = {threshold_key(th): {"tp_pred": 0, "n_pred": 0, "tp_gt": 0, "n_gt": 0} for th in thresholds}
    disp_err = []
    for t in range(p.num_frames):
        pp, gg = p.frame_points(t), g.frame_points(t)
        for th in thresholds:
            c = out[threshold_key(th)]
            c["n_pred"] += len(pp)
            c["n_gt"] += len(gg)
            if len(pp) and len(gg):
                dp, jg = cKDTree(gg[:, :3]).query(pp[:, :3], k=1)
                dg, _ = cKDTree(pp[:, :3]).query(gg[:, :3], k=1)
                c["tp_pred"] += int((dp <= th).sum())
                c["tp_gt"] += int((dg <= th).sum())
                if th == thresholds[0] and t + 1 < p.num_frames and len(g.frame_points(t + 1)):
                    near = dp <= th
                    disp_err.append(np.linalg.norm(pp[near, 3:6] - gg[jg[near], 3:6], axis=1))
    out["_disp_err_m"] = np.concatenate(disp_err) if disp_err else np.zeros(0)
    chamfer = []
    for t in range(p.num_frames):
        pp, gg = p.frame_points(t)[:, :3], g.frame_points(t)[:, :3]
        if len(pp) and len(gg):
            chamfer.append(0.5 * (cKDTree(gg).query(pp)[0].mean() + cKDTree(pp).query(gg)[0].mean()))
    pc, gc = p.counts > 0, g.counts > 0
    out["frames"] = {"tp": int((pc & gc).sum()), "n_pred": int(pc.sum()), "n_gt": int(gc.sum()),
                     "chamfer_sum_mm": float(np.sum(chamfer) * 1000), "chamfer_n": len(chamfer)}
    return out


def _onset_release(flow: ContactFlow) -> tuple[int | None, int | None]:
    active = np.nonzero(flow.counts > 0)[0]
    return (int(active[0]), int(active[-1])) if active.size else (None, None)


def finish_scores(counts: dict, thresholds=DEFAULT_THRESHOLDS) -> dict:
    """Precision/recall/F1 per threshold from (possibly summed) counts."""
    res = {}
    for th in thresholds:
        k = threshold_key(th)
        c = counts[k]
        prec = c["tp_pred"] / c["n_pred"] if c["n_pred"] else 0.0
        rec = c["tp_gt"] / c["n_gt"] if c["n_gt"] else 0.0
        res[f"precision_at_{k}"] = float(prec)
        res[f"recall_at_{k}"] = float(rec)
        res[f"f1_at_{k}"] = float(2 * prec * rec / (prec + rec)) if prec + rec > 0 else 0.0
    err = counts["_disp_err_m"]
    res["displacement_error_mm"] = float(err.mean() * 1000) if err.size else None
    return res


def score_flow(pred: ContactFlow, gt: ContactFlow, thresholds=DEFAULT_THRESHOLDS) -> dict:
    """Scores of one clip (keys carry the threshold: ``f1_at_1cm``, ``precision_at_5mm`` ...)."""
    counts = contact_counts(pred, gt, thresholds)
    res = finish_scores(counts, thresholds)
    fr = counts["frames"]
    res["chamfer_mm"] = fr["chamfer_sum_mm"] / fr["chamfer_n"] if fr["chamfer_n"] else None
    res["frame_precision"] = fr["tp"] / fr["n_pred"] if fr["n_pred"] else None
    res["frame_recall"] = fr["tp"] / fr["n_gt"] if fr["n_gt"] else None
    (po, pr), (go, gr) = _onset_release(pred), _onset_release(gt)
    res["onset_frame_error"] = None if po is None or go is None else po - go
    res["release_frame_error"] = None if pr is None or gr is None else pr - gr
    res["gt_contact_frames"] = int((gt.counts > 0).sum())
    res["pred_contact_frames"] = int((pred.counts > 0).sum())
    res["counts"] = {k: v for k, v in counts.items() if not k.startswith("_")}
    res["displacement_error_sum_mm"] = float(counts["_disp_err_m"].sum() * 1000)
    res["displacement_error_n"] = int(counts["_disp_err_m"].size)
    return res


def score_missed(gt: ContactFlow, thresholds=DEFAULT_THRESHOLDS, reason: str = "no_output") -> dict:
    """The score of an episode that produced no flow (skipped, rejected or failed): every
    ground-truth point and contact frame is a miss (an episode without ground-truth contact
    scores nothing either way)."""
    empty = ContactFlow.from_frames([np.zeros((0, 7), np.float32)] * gt.num_frames, gt.fps, gt.camera,
                                    agents=gt.agents, coordinate_frame="world")
    res = score_flow(empty, gt, thresholds)
    res["missed"] = reason
    return res


def _pooled(per_episode: list[dict], thresholds) -> dict:
    total = {threshold_key(th): {"tp_pred": 0, "n_pred": 0, "tp_gt": 0, "n_gt": 0} for th in thresholds}
    frames = {"tp": 0, "n_pred": 0, "n_gt": 0, "chamfer_sum_mm": 0.0, "chamfer_n": 0}
    for s in per_episode:
        for k, c in s["counts"].items():
            target = frames if k == "frames" else total[k]
            for f in c:
                target[f] += c[f]
    out = {}
    for th in thresholds:
        k = threshold_key(th)
        c = total[k]
        prec = c["tp_pred"] / c["n_pred"] if c["n_pred"] else 0.0
        rec = c["tp_gt"] / c["n_gt"] if c["n_gt"] else 0.0
        out[f"f1_at_{k}"] = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
    out["chamfer_mm"] = frames["chamfer_sum_mm"] / frames["chamfer_n"] if frames["chamfer_n"] else np.nan
    out["frame_precision"] = frames["tp"] / frames["n_pred"] if frames["n_pred"] else np.nan
    out["frame_recall"] = frames["tp"] / frames["n_gt"] if frames["n_gt"] else np.nan
    return out | {"_frames": frames}


def bootstrap_ci(per_episode: list[dict], thresholds=DEFAULT_THRESHOLDS, samples: int = 1000,
                 seed: int = 0) -> dict:
    """95% percentile-bootstrap intervals of the pooled metrics, resampling episodes."""
    rng = np.random.default_rng(seed)
    n = len(per_episode)
    draws: dict[str, list[float]] = {}
    for _ in range(samples):
        pick = rng.integers(0, n, n)
        for k, v in _pooled([per_episode[i] for i in pick], thresholds).items():
            if not k.startswith("_"):
                draws.setdefault(k, []).append(v)
    out = {}
    for k, v in draws.items():
        v = np.asarray(v, float)
        v = v[np.isfinite(v)]
        out[k] = [float(np.percentile(v, 2.5)), float(np.percentile(v, 97.5))] if len(v) else None
    return out


def aggregate_scores(per_episode: list[dict], thresholds=DEFAULT_THRESHOLDS, ci_samples: int = 1000) -> dict:
    """Pool counts over episodes; average absolute onset/release errors; 95% bootstrap CIs."""
    if not per_episode:
        return {"episodes": 0}
    pooled = _pooled(per_episode, thresholds)
    total = {threshold_key(th): {"tp_pred": 0, "n_pred": 0, "tp_gt": 0, "n_gt": 0} for th in thresholds}
    for s in per_episode:
        for k, c in s["counts"].items():
            if k == "frames":
                continue
            for f in c:
                total[k][f] += c[f]
    n_disp = sum(s["displacement_error_n"] for s in per_episode)
    total["_disp_err_m"] = np.array([sum(s["displacement_error_sum_mm"] for s in per_episode) / 1000 / n_disp]) \
        if n_disp else np.zeros(0)
    res = finish_scores(total, thresholds)
    for key in ("onset_frame_error", "release_frame_error"):
        vals = [abs(s[key]) for s in per_episode if s.get(key) is not None]
        res[f"{key}_abs_mean"] = float(np.mean(vals)) if vals else None
        res[f"{key}_abs_max"] = int(np.max(vals)) if vals else None
        res[f"{key.replace('_error', '')}_within_1_frame"] = float(np.mean([v <= 1 for v in vals])) if vals else None
    res["chamfer_mm"] = None if not np.isfinite(pooled["chamfer_mm"]) else float(pooled["chamfer_mm"])
    res["frame_precision"] = None if not np.isfinite(pooled["frame_precision"]) else float(pooled["frame_precision"])
    res["frame_recall"] = None if not np.isfinite(pooled["frame_recall"]) else float(pooled["frame_recall"])
    res["episodes"] = len(per_episode)
    res["episodes_missed"] = sum(1 for s in per_episode if s.get("missed"))
    if ci_samples and len(per_episode) > 1:
        res["ci95"] = bootstrap_ci(per_episode, thresholds, ci_samples)
    return res


def object_frame_flow_distance(flow_a: ContactFlow, poses_a: np.ndarray, flow_b: ContactFlow,
                               poses_b: np.ndarray) -> dict:
    """Distance of two flows of the same object motion, in the object frame.

    Each flow's points are moved into the object frame with its episode's object poses
    ``T_world_object`` (T, 4, 4). Frames are aligned at contact onset. Reported: the mean over
    aligned frames with contact in both of the symmetric Chamfer distance (mean of the two
    directed mean nearest-neighbour distances), the symmetric Chamfer of the union of all
    contact points (the contact patch on the object), and the onset/duration of each.
    """
    def object_frame(flow, poses):
        f = _world(flow)
        return [transform_points(invert(poses[t]), f.frame_points(t)[:, :3].astype(np.float64))
                for t in range(f.num_frames)]

    def chamfer(a, b):
        return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())

    A, B = object_frame(flow_a, poses_a), object_frame(flow_b, poses_b)
    oa, _ = _onset_release(flow_a)
    ob, _ = _onset_release(flow_b)
    if oa is None or ob is None:
        return {"per_frame_chamfer_mm": None, "patch_chamfer_mm": None, "aligned_frames": 0}
    per = []
    for k in range(min(len(A) - oa, len(B) - ob)):
        a, b = A[oa + k], B[ob + k]
        if len(a) and len(b):
            per.append(chamfer(a, b))
    ua, ub = np.concatenate([x for x in A if len(x)]), np.concatenate([x for x in B if len(x)])
    return {"per_frame_chamfer_mm": float(np.mean(per) * 1000) if per else None,
            "patch_chamfer_mm": float(chamfer(ua, ub) * 1000), "aligned_frames": len(per),
            "onset_a": oa, "onset_b": ob,
            "contact_frames_a": int((flow_a.counts > 0).sum()), "contact_frames_b": int((flow_b.counts > 0).sum())}
