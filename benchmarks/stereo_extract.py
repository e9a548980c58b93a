"""Extraction F1 with SGBM stereo depth vs the simulator's true depth, on the same episodes.

For each embodiment this runs the CLI (the commands are printed and stored in the result):

    contactflow simulate --out DIR/E --episodes N --embodiment E --stereo-baseline B --failure-rate 0 \\
        --varied --object-scale 0.6 1.1 --objects lego jenga cube_small duck mug sphere_small 'toys/*' --seed S
    contactflow extract --dataset DIR/E --out DIR/E_true --score --json            # + kinematics-only, oracle_pose
    contactflow extract --dataset DIR/E --out DIR/E_sgbm --score --depth sgbm --no-baselines --allow-skips --json
    contactflow extract ... --depth sgbm --max-invalid-depth 0.9 ...   # the depth QC gate at 90% unknown

Both extractions use the ``oracle_masks`` backends without sensor noise, so the depth is the only
difference: the renderer's depth of ``exterior`` ("true depth") or ``backends.depth.SGBMStereo``
(the CLI's ``--depth sgbm`` defaults) on ``exterior`` | ``exterior_right`` (rendered
``--stereo-baseline`` to the right, stored as h264 video like every camera). Episodes that give no
output (skipped, rejected) score as all misses. It also measures the SGBM depth error against the
true depth on the object and robot pixels (the segmentation's ``object/`` and ``robot/`` labels):
the median absolute error per episode (over its frames' pixels with an estimate), the median over
episodes with a 95% bootstrap interval (2,000 resamples of the episodes), and the fraction of those
pixels with an estimate (coverage).

    python benchmarks/stereo_extract.py --out /tmp/stereo_bench --episodes 10 [--workers 1]

writes ``DIR/stereo_extract.json`` and prints the markdown table (docs/readers.md, docs/extract.md).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

EMBODIMENTS = ("panda", "kuka_wsg50")
OBJECTS = ["lego", "jenga", "cube_small", "duck", "mug", "sphere_small", "toys/*"]
CLI = [sys.executable, "-c", "import sys; from contactflow.cli.main import main; sys.exit(main())"]


def _run(args: list[str], log: list[str], allow: tuple[int, ...] = (0,)) -> str:
    log.append("contactflow " + " ".join(shlex.quote(a) for a in args))
    print(log[-1], flush=True)
    proc = subprocess.run(CLI + args, capture_output=True, text=True)
    if proc.returncode not in allow:
        raise RuntimeError(f"{log[-1]} exited {proc.returncode}: {proc.stderr[-2000:]}")
    return proc.stdout


def depth_errors(dataset: Path) -> dict:
    """SGBM (CLI defaults) vs true depth of ``exterior`` on object/robot pixels, per episode."""
    from contactflow.backends.depth import add_stereo_depth, make_estimator
    from contactflow.data.readers import open_dataset

    ds = open_dataset(dataset)
    per_ep, coverage = [], []
    for i in range(len(ds)):
        ep = ds.load_episode(i)
        st = ep.cameras["exterior"]
        gt = np.asarray(st.depth.read_all(), np.float64)
        seg = np.asarray(st.segmentation.read_all())
        ids = [k for k, v in st.segmentation_labels.items() if v.startswith(("object/", "robot/"))]
        add_stereo_depth(ep, make_estimator("sgbm"), cameras=["exterior"], replace=True)
        est = np.asarray(ep.cameras["exterior"].depth.read_all(), np.float64)
        mask = np.isin(seg, ids) & np.isfinite(gt)
        ok = mask & np.isfinite(est)
        coverage.append(float(ok.sum() / max(mask.sum(), 1)))
        per_ep.append(float(np.median(np.abs(est - gt)[ok])) if ok.any() else float("nan"))
    e = np.array(per_ep)
    e = e[np.isfinite(e)]
    rng = np.random.default_rng(0)
    boot = [np.median(e[rng.integers(0, len(e), len(e))]) for _ in range(2000)]
    return {"episodes": len(per_ep), "median_abs_err_m": float(np.median(e)),
            "ci95": [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))],
            "coverage": float(np.mean(coverage)), "per_episode_m": per_ep}


def _row(s: dict, key: str) -> str:
    ci = (s.get("ci95") or {}).get(key)
    v = s.get(key)
    return "-" if v is None else f"{v:.3f}" + (f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "")


def table(result: dict) -> str:
    rows = ["| embodiment | depth / method | episodes (no output) | F1@5mm [95% CI] | F1@1cm [95% CI] | Chamfer mm |",
            "|---|---|---|---|---|---|"]
    for emb, r in result["embodiments"].items():
        for label, s in (("true depth (renderer), pipeline oracle_masks", r["true"]),
                         ("SGBM stereo depth, pipeline oracle_masks", r["sgbm"]),
                         ("SGBM stereo depth, --max-invalid-depth 0.9", r["sgbm_gate09"]),
                         ("kinematics-only baseline (no depth)", r["kinematics_only"]),
                         ("upper bound: oracle_pose, true depth", r["oracle_pose"])):
            ch = s.get("chamfer_mm")
            rows.append(f"| {emb} | {label} | {s['episodes']} ({s.get('episodes_missed', 0)}) | "
                        f"{_row(s, 'f1_at_5mm')} | {_row(s, 'f1_at_1cm')} | {'-' if ch is None else f'{ch:.1f}'} |")
    rows += ["", "| embodiment | SGBM median abs depth error on object + robot pixels, m [95% CI] | coverage | "
             "episodes |", "|---|---|---|---|"]
    for emb, r in result["embodiments"].items():
        d = r["depth_error"]
        rows.append(f"| {emb} | {d['median_abs_err_m']:.4f} [{d['ci95'][0]:.4f}, {d['ci95'][1]:.4f}] | "
                    f"{d['coverage']:.2f} | {d['episodes']} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--episodes", type=int, default=10, help="episodes per embodiment")
    ap.add_argument("--baseline", type=float, default=0.06, help="stereo baseline, m")
    ap.add_argument("--seed", type=int, default=300)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--embodiments", nargs="+", default=list(EMBODIMENTS))
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    result = {"episodes_per_embodiment": a.episodes, "baseline_m": a.baseline, "commands": [], "embodiments": {}}
    t0 = time.time()
    for emb in a.embodiments:
        data = a.out / emb
        if not (data / "meta").is_dir():
            _run(["simulate", "--out", str(data), "--episodes", str(a.episodes), "--embodiment", emb,
                  "--stereo-baseline", str(a.baseline), "--failure-rate", "0", "--varied", "--object-scale", "0.6",
                  "1.1", "--objects", *OBJECTS, "--seed", str(a.seed), "--workers", str(a.workers)],
                 result["commands"])
        common = ["--score", "--json", "--no-progress", "--allow-skips", "--workers", str(a.workers)]
        true = json.loads(_run(["extract", "--dataset", str(data), "--out", str(a.out / f"{emb}_true"), *common],
                               result["commands"]))
        sgbm = json.loads(_run(["extract", "--dataset", str(data), "--out", str(a.out / f"{emb}_sgbm"), "--depth",
                                "sgbm", "--no-baselines", *common], result["commands"]))
        loose = json.loads(_run(["extract", "--dataset", str(data), "--out", str(a.out / f"{emb}_sgbm_gate09"),
                                 "--depth", "sgbm", "--max-invalid-depth", "0.9", "--no-baselines", *common],
                                result["commands"]))
        result["embodiments"][emb] = {
            "true": true["score"][emb], "sgbm": sgbm["score"][emb], "sgbm_gate09": loose["score"][emb],
            "sgbm_gate09_not_done": loose.get("not_done", {}),
            "kinematics_only": true["baselines"]["kinematics_only"]["score"][emb],
            "oracle_pose": true["baselines"]["oracle_pose"]["score"][emb],
            "sgbm_not_done": sgbm.get("not_done", {}), "true_not_done": true.get("not_done", {}),
            "depth_error": depth_errors(data)}
    result["wall_seconds"] = time.time() - t0
    (a.out / "stereo_extract.json").write_text(json.dumps(result, indent=2))
    print(table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
