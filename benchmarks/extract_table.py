"""The extraction accuracy table (README / docs/extract.md) from `contactflow extract --score --json`
summaries: the pipeline, the kinematics-only baseline and the oracle_pose upper bound per
embodiment and task type, with 95% bootstrap CIs, and the issue-15 goals checked.

Usage: python -m benchmarks.extract_table OUT_DIR [SWEEP_DIR] [--embodiments panda,kuka_wsg50,sim_hand]
       python -m benchmarks.extract_table --rescore-kinematics OUT_DIR DATA_DIR
OUT_DIR holds the runs ``<embodiment>_<task>_<run>/`` (their manifests) and their ``.json``
summaries (a run counts once its summary exists), ``<run>`` one of ``noisy_masks``
(oracle_masks + baselines, default noise), ``clean_masks`` (oracle_masks, no noise),
``noisy_geometric`` (geometric, default noise). For ``sim_hand`` the pipeline is the human one on
the recorded hand mesh (``oracle_hand_mesh``, object from its mask + depth) and its clean runs
carry the baselines too (no geometric set).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from contactflow.extract.score import aggregate_scores

TASKS = ("pick", "push", "near_miss")
EMBODIMENTS = ("panda", "kuka_wsg50", "sim_hand")
SWEEP_EMBODIMENTS = ("panda", "kuka_wsg50")
"""The noise sweep's columns (the grippers)."""
PIPELINE_NAME = {"sim_hand": "oracle_hand_mesh"}
"""The backend set the pipeline rows name, per embodiment (default ``oracle_masks``)."""


def _records(out: Path, emb: str, task: str, run: str) -> list[dict] | None:
    p = out / f"{emb}_{task}_{run}" / "manifest.jsonl"
    if not (out / f"{emb}_{task}_{run}.json").exists() or not p.exists():
        return None  # not run, or not finished
    final = {}
    for line in p.read_text().splitlines():
        r = json.loads(line)
        final[r["id"]] = r
    return list(final.values())


def _scores(recs: list[dict] | None, method: str | None) -> list[dict] | None:
    if recs is None:
        return None
    got = [r.get("score") if method is None else r.get("baseline_scores", {}).get(method) for r in recs]
    return [s for s in got if s is not None]


def _agg(scores: list[dict] | None) -> dict | None:
    if not scores:
        return None
    s = aggregate_scores(scores)
    fp = sum(x["counts"]["frames"]["n_pred"] - x["counts"]["frames"]["tp"] for x in scores)
    s["false_contact_frames_per_episode"] = fp / len(scores)
    return s


def _cell(s: dict | None, key: str, digits: int = 3) -> str:
    if not s or s.get(key) is None:
        return "-"
    ci = (s.get("ci95") or {}).get(key)
    return f"{s[key]:.{digits}f}" + (f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "")


def _row(group: str, method: str, s: dict | None) -> str:
    if not s:
        return f"| {group} | {method} | not run | | | | | | |"
    f = lambda k, d=2: "-" if s.get(k) is None else f"{s[k]:.{d}f}"  # noqa: E731
    return (f"| {group} | {method} | {s['episodes']} ({s.get('episodes_missed', 0)}) | {_cell(s, 'f1_at_5mm')} | "
            f"{_cell(s, 'f1_at_1cm')} | {f('chamfer_mm', 1)} | {f('frame_precision')} / {f('frame_recall')} | "
            f"{f('false_contact_frames_per_episode', 1)} | "
            f"{f('onset_frame_error_abs_mean')} / {f('release_frame_error_abs_mean')} |")


METHODS = (("pipeline, {pipe}, default noise", "noisy_masks", None),
           ("kinematics-only baseline, default noise", "noisy_masks", "kinematics_only"),
           ("upper bound: oracle_pose, default noise", "noisy_masks", "oracle_pose"),
           ("pipeline, {pipe}, no noise", "clean_masks", None),
           ("kinematics-only baseline, no noise", "clean_masks", "kinematics_only"),
           ("pipeline, geometric, default noise", "noisy_geometric", None))
HAND_EXTRA = (("upper bound: oracle_pose, no noise", "clean_masks", "oracle_pose"),)
"""Rows only the simulated hand's runs have (its clean runs carry the baselines)."""


def _methods(emb: str) -> tuple:
    pipe = PIPELINE_NAME.get(emb, "oracle_masks")
    rows = tuple((n.format(pipe=pipe), r, m) for n, r, m in METHODS)
    return rows[:5] + HAND_EXTRA if emb == "sim_hand" else rows


def table(out: Path, embodiments=EMBODIMENTS) -> str:
    rows = ["| embodiment / task | method | episodes (no output) | F1@5mm [95% CI] | F1@1cm [95% CI] | "
            "Chamfer mm | frame P / R | false contact frames / episode | onset / release abs err (frames) |",
            "|---|---|---|---|---|---|---|---|---|"]
    goals = []
    for emb in embodiments:
        methods = _methods(emb)
        for task in TASKS + ("all",):
            g = f"{emb} / {task}"
            agg = {}
            for name, run, method in methods:
                if task == "all":
                    parts = [_scores(_records(out, emb, t, run), method) for t in TASKS]
                    sc = None if any(p is None for p in parts) else [x for p in parts for x in p]
                else:
                    sc = _scores(_records(out, emb, task, run), method)
                agg[name] = _agg(sc)
                rows.append(_row(g, name, agg[name]))
            p, k, c = (agg[methods[i][0]] for i in (0, 1, 3))
            geo = agg.get(methods[5][0]) if methods[5][1] == "noisy_geometric" else None
            if task == "near_miss":
                continue  # no ground-truth contact: F1 is 0 for every method; see false contact frames
            if p and k:
                d = p["f1_at_5mm"] - k["f1_at_5mm"]
                pipe = PIPELINE_NAME.get(emb, "oracle_masks")
                goals.append(f"- {g}: {pipe} - kinematics-only = {d:+.3f} F1@5mm (goal >= +0.05: "
                             f"{'met' if d >= 0.05 else 'MISSED'})")
            if p and c:
                d = c["f1_at_5mm"] - p["f1_at_5mm"]
                goals.append(f"- {g}: default noise costs {d:+.3f} F1@5mm (goal <= 0.1: "
                             f"{'met' if d <= 0.1 else 'MISSED'})")
            if geo and k:
                d = geo["f1_at_5mm"] - k["f1_at_5mm"]
                goals.append(f"- {g}: geometric - kinematics-only = {d:+.3f} F1@5mm (goal >= 0: "
                             f"{'met' if d >= 0 else 'MISSED'})")
    return "\n".join(rows) + "\n\nGoals (issue 15):\n" + "\n".join(goals)


def _manifest(folder: Path) -> list[dict]:
    final = {}
    for line in (folder / "manifest.jsonl").read_text().splitlines():
        r = json.loads(line)
        final[r["id"]] = r
    return list(final.values())


def sweep_table(sweep: Path, out: Path) -> str:
    """F1@5mm of oracle_masks vs each noise alone (runs ``<embodiment>__<noise>`` in ``sweep``, on
    the first episodes of the pick sets), next to the same episodes without noise (from the
    ``clean_masks`` runs in ``out``)."""
    runs = {}
    for p in sorted(sweep.glob("*__*.json")):
        emb, noise = p.stem.split("__", 1)
        runs[emb, noise] = _manifest(sweep / p.stem)
    noises = sorted({n for _, n in runs})
    rows = ["| noise (alone) | " + " | ".join(f"{e} F1@5mm [95% CI] (episodes)" for e in SWEEP_EMBODIMENTS) + " |",
            "|---|" + "---|" * len(SWEEP_EMBODIMENTS)]
    fmt = lambda s: "-" if not s else f"{_cell(s, 'f1_at_5mm')} ({s['episodes']})"  # noqa: E731
    ref = []
    for emb in SWEEP_EMBODIMENTS:
        ids = {r["id"] for (e, _), recs in runs.items() if e == emb for r in recs}
        clean = _records(out, emb, "pick", "clean_masks") or []
        ref.append(_agg([r["score"] for r in clean if r["id"] in ids and r.get("score")]))
    rows.append("| none (the same episodes) | " + " | ".join(fmt(s) for s in ref) + " |")
    for n in noises:
        cells = (fmt(_agg(_scores(runs.get((e, n)), None))) for e in SWEEP_EMBODIMENTS)
        rows.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def rescore_kinematics(out: Path, data: Path) -> int:
    """Recompute the kinematics-only scores of every ``*_noisy_masks`` run in ``out`` from the
    datasets in ``data`` (``<embodiment>_<task>/``), with the same noise and seed as the runner
    (``DEFAULT_NOISE``, seed = episode index), and add them (without noise) to the
    ``*_clean_masks`` runs; rewrite the manifests. For runs made before a fix of the baseline
    (the pipeline's and the upper bound's scores are kept as they are) and for the clean
    baseline row (cheap: no perception)."""
    from contactflow.data.lerobot import LeRobotDataset
    from contactflow.extract.human.baseline import hand_kinematics_only_flow
    from contactflow.extract.robot.baseline import kinematics_only_flow
    from contactflow.extract.score import score_flow
    from contactflow.sim.noise import DEFAULT_NOISE, apply_sensor_noise

    n = 0
    folders = [(f, DEFAULT_NOISE) for f in sorted(out.glob("*_noisy_masks"))] + \
        [(f, None) for f in sorted(out.glob("*_clean_masks"))]
    for folder, noise in folders:
        if not folder.is_dir():
            continue
        name = folder.name.rsplit("_", 2)[0]
        ds = LeRobotDataset(str(data / name))
        lines = []
        for line in (folder / "manifest.jsonl").read_text().splitlines():
            r = json.loads(line)
            if "baseline_scores" in r or noise is None:
                ep = ds.load_episode(r["index"])
                ep = ep if noise is None else apply_sensor_noise(ep, noise, seed=r["index"])
                flow = hand_kinematics_only_flow(ep) if name.startswith("sim_hand") else \
                    kinematics_only_flow(ep, dataset_root=str(data / name))
                score = score_flow(flow, ep.ground_truth["contact_patch"])
                r.setdefault("baseline_scores", {})["kinematics_only"] = score
                n += 1
            lines.append(json.dumps(r))
        (folder / "manifest.jsonl").write_text("\n".join(lines) + "\n")
    return n


if __name__ == "__main__":
    if sys.argv[1] == "--rescore-kinematics":
        print(f"rescored {rescore_kinematics(Path(sys.argv[2]), Path(sys.argv[3]))} episodes")
        sys.exit(0)
    args = list(sys.argv[1:])
    chosen = EMBODIMENTS
    if "--embodiments" in args:
        k = args.index("--embodiments")
        chosen = tuple(args[k + 1].split(","))
        del args[k:k + 2]
    print(table(Path(args[0]), chosen))
    if len(args) > 1:
        print()
        print(sweep_table(Path(args[1]), Path(args[0])))
