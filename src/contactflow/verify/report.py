"""The verify section of the demo HTML report: per candidate a filmstrip (frames 0, middle and
last of the imagined rollout, and of the executed one), the judge's verdict and the real
outcome, under a table of the verifier's figures with their CIs.

:func:`verify_section_html` takes the result of ``contactflow verify`` (``measure_verifier`` per
embodiment, run with ``save_dir`` so the videos are on disk) and writes its PNGs under an assets
folder; the returned HTML fragment uses paths relative to the page.
"""

from __future__ import annotations

from html import escape
from pathlib import Path

import numpy as np

from contactflow.core.errors import ValidationError
from contactflow.report.media import write_png

EXPLANATION = (
    "Each scene gets K candidate plans (the clean scripted grasp, a grasp that misses, one that drops the "
    "cube, a path that knocks it over, and clean plans with random grasp/place offsets), in a shuffled order. "
    "The world model imagines all K from the real first frame and each plan's anticipated contact flow; the "
    "judge accepts or rejects each imagined rollout; every plan is also executed in the simulator to know the "
    "real outcome. Precision is the success rate of what the judge accepts (what the loop would execute), "
    "recall the share of really successful plans it accepts; the base rate is the success rate of proposing "
    "blindly. The robot is absent from imagined rollouts: the model is conditioned on the object side of the "
    "contact only, never on the actor.")


def filmstrip(video: np.ndarray, scale: int = 2, gap: int = 2) -> np.ndarray:
    """Frames 0, middle and last of a (T, H, W, 3) uint8 video side by side (nearest upscaled)."""
    v = np.asarray(video)
    if v.ndim != 4 or v.shape[-1] != 3 or len(v) == 0:
        raise ValidationError("video", "(T, H, W, 3) frames", f"shape {v.shape}")
    idx = [0, (len(v) - 1) // 2, len(v) - 1]
    frames = [np.repeat(np.repeat(v[i], scale, 0), scale, 1) for i in idx]
    H = frames[0].shape[0]
    sep = np.full((H, gap, 3), 255, np.uint8)
    out = [frames[0]]
    for f in frames[1:]:
        out += [sep, f]
    return np.concatenate(out, 1).astype(np.uint8)


def _fmt(ci) -> str:
    if not ci or ci.get("value") is None:
        return "undefined"
    lo, hi = ci["ci"]
    return f"{ci['value']:.2f} [{lo:.2f}, {hi:.2f}]" if lo is not None else f"{ci['value']:.2f}"


def summary_table_html(result: dict, model_label: str) -> str:
    s = result["summary"]
    rows = [("base rate (propose blindly)", "", "", _fmt(s["base_success_rate"]), "100%"),
            ("random pick", "", "", _fmt(s["baselines"]["random_pick"]["executed_success"]), "100%"),
            ("reject all", "undefined", "0", "(never acts)", "0%")]
    for wm, label in (("model", model_label), ("simulator", "simulator as world model (upper bound)")):
        if wm in s:
            m = s[wm]
            rows.append((label, _fmt(m["precision"]), _fmt(m["recall"]), _fmt(m["executed_success"]),
                         f"{m['acted_fraction']:.0%}"))
    body = "".join("<tr>" + f"<td class='l'>{escape(r[0])}</td>" + "".join(f"<td>{escape(c)}</td>" for c in r[1:])
                   + "</tr>" for r in rows)
    return ("<table><tr><th class='l'>verifier</th><th>precision</th><th>recall</th><th>executed success</th>"
            f"<th>acted</th></tr>{body}</table><p class='note'>{s['scenes']} scenes, {s['candidates']} candidates, "
            "95% CIs from a scene bootstrap.</p>")


def verify_section_html(results: dict, assets: str | Path, rel: str = "assets", max_scenes: int = 2,
                        model_label: str | None = None) -> str:
    """The report's verify section.

    Args:
        results: ``{"embodiments": {name: measure_verifier result}}`` (the JSON of
            ``contactflow verify --save DIR --out FILE``) or one ``measure_verifier`` result.
        assets: folder the filmstrip PNGs are written to.
        rel: how the page refers to ``assets``.
        max_scenes: scenes shown per embodiment (all their candidates).
    """
    per_emb = results["embodiments"] if "embodiments" in results else {results["embodiment"]: results}
    label = model_label or results.get("model") or "world model"
    assets = Path(assets)
    parts = ["<h2>Propose, imagine, verify, act</h2>", f"<p class='note'>{escape(EXPLANATION)}</p>"]
    for emb, res in per_emb.items():
        parts.append(f"<h3>{escape(emb)}</h3>")
        parts.append(summary_table_html(res, label))
        seeds = list(dict.fromkeys(r["seed"] for r in res["candidates"]))[:max_scenes]
        for seed in seeds:
            recs = [r for r in res["candidates"] if r["seed"] == seed]
            rows = []
            for r in recs:
                wm = "model" if "model" in r else "simulator"
                saved = r[wm].get("saved")
                cells = []
                if saved and Path(saved).is_file():
                    data = np.load(saved)
                    for key, name in (("imagined", "imagined"), ("executed", "executed")):
                        if key in data:
                            png = write_png(assets / f"verify_{emb}_{seed}_{r['position']}_{key}.png",
                                            filmstrip(data[key]))
                            cells.append(f"<figure><img src='{rel}/{png.name}' alt='{name}'>"
                                         f"<figcaption>{name} (0, mid, last)</figcaption></figure>")
                else:
                    cells.append("<em>videos not saved (run with --save)</em>")
                verdict = "accept" if r[wm]["accepted"] else "reject"
                chosen = " (executed by the loop)" if r[wm]["chosen"] else ""
                real = "success" if r["real_success"] else "failure"
                agree = "agrees" if r[wm]["accepted"] == r["real_success"] else "wrong"
                kind = "clean" if r["kind"] == "none" else r["kind"]  # failure mode "none" = the clean plan
                desc = kind + (f" grasp {r['grasp_offset']} place {r['place_offset']}" if r["kind"] == "perturbed"
                               else "")
                rows.append(f"<tr><td class='l'>{escape(desc)}</td><td class='l'><div class='videos'>{''.join(cells)}"
                            f"</div></td><td class='l'>judge: <b>{verdict}</b>{chosen}<br>"
                            f"<small>{escape(r[wm]['reason'])}</small></td><td class='l'>real: <b>{real}</b> "
                            f"({agree})</td></tr>")
            parts.append(f"<h4>scene {seed}</h4><table><tr><th class='l'>candidate</th><th class='l'>filmstrips</th>"
                         f"<th class='l'>verdict</th><th class='l'>outcome</th></tr>{''.join(rows)}</table>")
    return "\n".join(parts)


def markdown_tables(results: dict) -> str:
    """The verifier figures (per embodiment) and the policy-evaluation correlations as markdown,
    from a ``contactflow verify`` result (``{"embodiments": {...}}``)."""
    per_emb = results["embodiments"] if "embodiments" in results else {results["embodiment"]: results}
    label = results.get("model") or "learned model"
    lines = ["| embodiment | verifier | precision | recall | accuracy | executed success | acted | scenes x K |",
             "|---|---|---|---|---|---|---|---|"]
    for emb, r in per_emb.items():
        s = r["summary"]
        nk = f"{s['scenes']} x {r.get('num_candidates', '?')}"
        lines.append(f"| {emb} | base rate (propose blindly) | | | | {_fmt(s['base_success_rate'])} | 100% | {nk} |")
        lines.append(f"| {emb} | random pick | | | | {_fmt(s['baselines']['random_pick']['executed_success'])} | 100% "
                     f"| {nk} |")
        acc = s["baselines"]["reject_all"]["accuracy"]
        lines.append(f"| {emb} | reject all | undefined | 0 | {acc:.2f} | (never acts) | 0% | {nk} |")
        for wm, name in (("model", label), ("simulator", "simulator as world model (upper bound)")):
            if wm in s:
                m = s[wm]
                lines.append(f"| {emb} | {name} | {_fmt(m['precision'])} | {_fmt(m['recall'])} | "
                             f"{_fmt(m['accuracy'])} | {_fmt(m['executed_success'])} | {m['acted_fraction']:.0%} "
                             f"| {nk} |")
    lines += ["", "| embodiment | anticipation object | F1@1cm vs executed ground truth | candidates with contact |",
              "|---|---|---|---|"]
    for emb, r in per_emb.items():
        for src, name in (("anticipation_recovered", "recovered (object_pose, partial cloud)"),
                          ("anticipation_oracle_mesh", "simulator mesh (upper bound)")):
            if src in r["summary"]:
                a = r["summary"][src]
                lines.append(f"| {emb} | {name} | {_fmt(a['f1_at_1cm_mean'])} | {a['candidates_with_contact']} |")
    lines += ["", "| embodiment | world model | Pearson | Spearman | mean abs error of the success rate |",
              "|---|---|---|---|---|"]
    for emb, r in per_emb.items():
        pe = r["policy_evaluation"]
        for wm, name in (("model", label), ("simulator", "simulator (upper bound)")):
            if wm in pe:
                lines.append(f"| {emb} | {name} | {_fmt(pe[wm]['pearson'])} | {_fmt(pe[wm]['spearman'])} | "
                             f"{pe[wm]['mean_abs_error']:.2f} |")
    lines += ["", "| embodiment | policy | real success | " + " | ".join(
        f"judged ({label if w == 'model' else 'simulator'})" for w in ("model", "simulator")) + " |",
        "|---|---|---|---|---|"]
    for emb, r in per_emb.items():
        for p, v in r["policy_evaluation"]["policies"].items():
            cells = [f"{v[f'judged_{w}']:.2f}" if v.get(f"judged_{w}") is not None else ""
                     for w in ("model", "simulator")]
            lines.append(f"| {emb} | {p} | {v['real_success']:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
