"""The demo end to end in its smallest form, with tiny random world models standing in for the
committed checkpoints (so the test pins the orchestration, not the models' quality)."""

import json

import numpy as np
import pytest

from contactflow.core.errors import ValidationError
from contactflow.demo import DemoConfig, run_demo


@pytest.fixture(scope="module")
def tiny_models(tmp_path_factory):
    from contactflow.model.world_model import ContactFlowWorldModel

    root = tmp_path_factory.mktemp("models")
    for i, name in enumerate(("demo_contactflow", "demo_silhouette", "demo_no_control")):
        ContactFlowWorldModel.from_preset("tiny", seed=i).save_pretrained(root / name)
    return root


def run(tmp_path, models, seed, extra_sections=None):
    cfg = DemoConfig(out=tmp_path / f"demo{seed}", quick=True, seed=seed, episodes_per_embodiment=1,
                     imagine_steps=2, videos=1, progress=False, models_dir=models, extraction_size=(96, 96))
    return run_demo(cfg, extra_sections=extra_sections)


@pytest.mark.slow
def test_quick_demo_report_comes_from_the_run(tmp_path, tiny_models):
    seen = []

    def section(out):  # how `contactflow demo` adds its verify section (cli/demo.py)
        seen.append(out)
        return ["<h2>extra section 42</h2>"], {"verify": {"panda": {"scenes": 1}}}

    a = run(tmp_path, tiny_models, seed=0, extra_sections=section)
    assert seen == [tmp_path / "demo0"]
    assert "<h2>extra section 42</h2>" in (tmp_path / "demo0" / "report" / "index.html").read_text()
    assert a["verify"] == {"panda": {"scenes": 1}} and "extra_sections_s" in a["timings"]
    b = run(tmp_path, tiny_models, seed=1)
    on_disk = json.loads((tmp_path / "demo0" / "report.json").read_text())
    assert on_disk["rollouts"].keys() == {"panda", "kuka_wsg50"}
    assert (tmp_path / "demo0" / "report" / "index.html").is_file()
    for emb in ("panda", "kuka_wsg50"):
        # one row per clip evaluated, one clip per held-out episode
        assert len(a["rollouts"][emb]["per_clip"]) == 1
        assert a["extraction"][emb]["episodes"] == 1
        # oracle-mask extraction of a clean grasp (README, 10 scenes: F1@1cm 0.98 Panda, 0.92 Kuka;
        # one scene at 96x96: seed 0 0.985 and 0.999, seed 1 0.856 and 0.890); a broken stage drops it far below
        assert a["extraction"][emb]["f1_at_1cm"] >= 0.8
        assert a["extraction"][emb]["status"] == {"done": 1}
        # every model is scored once per decoding (default: direct and first-frame composite)
        assert {"contact flow [direct]", "contact flow [first_frame_composite]",
                "first frame only [first_frame_composite]"} <= set(a["rollouts"][emb]["per_model"])
    # the numbers change with the seed: they are measured, not fixed
    pa = a["rollouts"]["panda"]["per_model"]["copy frame 0"]["psnr_masked"]
    pb = b["rollouts"]["panda"]["per_model"]["copy frame 0"]["psnr_masked"]
    assert np.isfinite(pa) and pa != pb
    assert a["settings"]["seeds"] != b["settings"]["seeds"]


def test_demo_refuses_a_foreign_output_folder(tmp_path, tiny_models):
    (tmp_path / "mine.txt").write_text("precious")
    with pytest.raises(ValidationError, match="--out"):
        run_demo(DemoConfig(out=tmp_path, quick=True, progress=False, models_dir=tiny_models))
    assert (tmp_path / "mine.txt").read_text() == "precious"


def test_demo_config_refuses_unknown_decodings():
    with pytest.raises(ValidationError, match="decodes"):
        DemoConfig(decodes=("direct", "sharpest"))
    with pytest.raises(ValidationError, match="decodes"):
        DemoConfig(decodes=())
