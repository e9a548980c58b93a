"""Anticipated contact flow F1 vs the executed plan's ground truth: object recovered by object_pose
vs the simulator's mesh (upper bound), clean plans of held-out verify scenes."""
import json, sys, numpy as np
from dataclasses import replace
from contactflow.demo.scenes import demo_sim_config
from contactflow.demo.config import HELDOUT_SEED_BASE
from contactflow.verify.sim import sim_scene_observation, SimPlanPolicy, SimExecutor, sim_anticipator
from contactflow.extract.score import score_flow
out = {}
for emb in ("panda", "kuka_wsg50"):
    cfg = replace(demo_sim_config(), embodiment=emb)
    rows = []
    for i in range(int(sys.argv[1])):
        seed = HELDOUT_SEED_BASE + 500_000 + 100 + i
        scene = sim_scene_observation(cfg, seed)
        plan = SimPlanPolicy(cfg, seed).propose(scene.observation, 1, None)[0]
        gt = SimExecutor(cfg).episode(plan).ground_truth["contact_patch"]
        r = {"seed": seed}
        for src in ("recovered", "oracle"):
            s = score_flow(sim_anticipator(scene, src)(plan), gt)
            r[src] = {k: s[k] for k in ("f1_at_1cm", "f1_at_5mm", "onset_frame_error", "release_frame_error")}
        rows.append(r); print(emb, r, flush=True)
    out[emb] = {"rows": rows, **{f"{src}_f1_at_1cm_mean": float(np.mean([r[src]["f1_at_1cm"] for r in rows])) for src in ("recovered", "oracle")},
                **{f"{src}_f1_at_5mm_mean": float(np.mean([r[src]["f1_at_5mm"] for r in rows])) for src in ("recovered", "oracle")}}
json.dump(out, open(sys.argv[2], "w"), indent=2)
