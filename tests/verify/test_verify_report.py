"""The verify section of the report: filmstrips, verdicts, outcomes and the figures with CIs."""

import numpy as np

from contactflow.verify.report import filmstrip, verify_section_html
from contactflow.verify.sim import result_from_records


def test_filmstrip_takes_first_middle_last_frames():
    v = np.zeros((9, 4, 5, 3), np.uint8)
    v[:, :, :, 0] = np.arange(9)[:, None, None] * 10
    strip = filmstrip(v, scale=1, gap=1)
    assert strip.shape == (4, 5 * 3 + 2, 3)
    assert strip[0, 0, 0] == 0 and strip[0, 6, 0] == 40 and strip[0, 12, 0] == 80


def test_verify_section_shows_each_candidate(tmp_path):
    recs = []
    for seed in (1, 2):
        cands = (("none", True, True), ("dropped", False, True), ("perturbed", True, False))
        for i, (kind, ok, acc) in enumerate(cands):
            path = tmp_path / f"c{seed}_{i}.npz"
            np.savez_compressed(path, imagined=np.zeros((5, 8, 8, 3), np.uint8),
                                executed=np.ones((5, 8, 8, 3), np.uint8))
            recs.append({"seed": seed, "position": i, "kind": kind, "strategy": "none", "grasp_offset": [0.01, 0, 0],
                         "place_offset": [0.05, 0], "real_success": ok, "anticipation_recovered": {
                             "f1_at_1cm": 0.5, "f1_at_5mm": 0.3, "gt_contact_frames": 3},
                         "model": {"accepted": acc, "success": acc, "confidence": 0.8, "chosen": i == 0,
                                   "reason": "r", "saved": str(path)}})
    res = result_from_records({"embodiment": "panda", "candidates": recs, "scenes": []})
    assert res["summary"]["model"]["precision"]["value"] == 0.5 and res["summary"]["model"]["recall"]["value"] == 0.5
    html = verify_section_html({"model": "m", "embodiments": {"panda": res}}, tmp_path / "assets")
    assert html.count("<img") == 12 and html.count("judge: <b>accept</b>") == 4 and "real: <b>failure</b>" in html
    assert "base rate" in html and "simulator" not in html.split("<table>")[1]
    assert len(list((tmp_path / "assets").glob("*.png"))) == 12


def test_markdown_tables_list_every_verifier_and_baseline(tmp_path):
    recs = [{"seed": s, "position": i, "kind": k, "strategy": "none", "grasp_offset": None, "place_offset": None,
             "real_success": ok, "anticipation_recovered": {"f1_at_1cm": 0.4, "f1_at_5mm": 0.2, "gt_contact_frames": 3},
             "model": {"accepted": False, "chosen": False}, "simulator": {"accepted": ok, "chosen": ok}}
            for s in (1, 2, 3) for i, (k, ok) in enumerate((("none", True), ("dropped", False)))]
    from contactflow.verify.report import markdown_tables

    md = markdown_tables({"model": "m", "embodiments": {"panda": result_from_records(
        {"embodiment": "panda", "candidates": recs, "scenes": [], "num_candidates": 2})}})
    assert "| panda | reject all | undefined | 0 | 0.50 |" in md
    assert "| panda | simulator as world model (upper bound) | 1.00 [1.00, 1.00] | 1.00 [1.00, 1.00] |" in md
    assert "| panda | m | undefined | 0.00 [0.00, 0.00] |" in md and "3 x 2" in md
