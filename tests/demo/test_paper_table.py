"""The benchmark runner: checkpoints + held-out dataset -> predictions -> the paper-style table."""

import json

import numpy as np
import pytest

from contactflow.core.errors import ValidationError
from contactflow.demo import DemoConfig
from contactflow.demo.run import simulate_heldout
from contactflow.evaluation.paper_table import BASELINE, run_benchmark


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from contactflow.model.world_model import ContactFlowWorldModel

    root = tmp_path_factory.mktemp("bench")
    ContactFlowWorldModel.from_preset("tiny", seed=0).save_pretrained(root / "m")
    data = simulate_heldout(DemoConfig(episodes_per_embodiment=1, progress=False), "panda", 64, 64, root / "data")
    return root, data


@pytest.mark.slow
def test_benchmark_writes_one_row_per_model_plus_baseline(setup, tmp_path):
    root, data = setup
    result = run_benchmark({"cf": root / "m"}, data, tmp_path / "out", steps=1, start=12, progress=False, videos=1)
    rows = {r["approach"]: r for r in result["table"]["rows"]}
    assert set(rows) == {"cf", BASELINE}
    for r in rows.values():
        assert np.isfinite(r["values"]["psnr"]) and 0 < r["values"]["ssim"] <= 1
    # the network metrics have no weights here: skipped with the reason, never a fake number
    assert "lpips" in result["skipped"] and "lpips" not in rows["cf"]["values"]
    on_disk = json.loads((tmp_path / "out" / "table.json").read_text())
    assert on_disk["rows"] == result["table"]["rows"]
    assert (tmp_path / "out" / "report" / "index.html").is_file()
    results = json.loads((tmp_path / "out" / "results.json").read_text())["results"]
    assert len(results["cf"]["clips"]) == 1


def test_benchmark_rejects_a_window_that_does_not_fit(setup, tmp_path):
    root, data = setup
    with pytest.raises(ValidationError, match="start"):
        run_benchmark({"cf": root / "m"}, data, tmp_path / "out", steps=1, start=30, progress=False)


@pytest.mark.slow
def test_the_paper_protocol_draws_clips_with_the_seed_and_records_them(setup, tmp_path):
    root, data = setup
    result = run_benchmark({"cf": root / "m"}, data, tmp_path / "out", steps=1, start=None, clips=2, seed=3,
                           progress=False, videos=0)
    saved = json.loads((tmp_path / "out" / "results.json").read_text())
    assert saved["settings"]["clips"] == 2 and saved["settings"]["frame_stride"] == 1
    assert saved["clip_selection"] == result["clip_selection"] and len(result["clip_selection"]) == 2
    again = run_benchmark({"cf": root / "m"}, data, tmp_path / "out2", steps=1, start=None, clips=2, seed=3,
                          progress=False, videos=0)
    assert again["clip_selection"] == result["clip_selection"]
    with pytest.raises(ValidationError, match="clips"):
        run_benchmark({"cf": root / "m"}, data, tmp_path / "out3", steps=1, start=None, clips=10_000, progress=False)
