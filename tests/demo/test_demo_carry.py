"""`contactflow demo-model evaluate-carry`: the object-carry evaluation with the validated tracker."""

import json

from contactflow.cli.main import main
from contactflow.demo.carry import carry_clips, evaluate_carry
from contactflow.model.model_names import DEMO_MODELS_DIR as MODELS_DIR
from contactflow.model.world_model import ContactFlowWorldModel


def _heldout(tmp_path, seed: int):
    """One simulated held-out demo episode (`contactflow demo-model data`)."""
    held = tmp_path / "held"
    assert main(["demo-model", "data", "--out", str(held), "--episodes", "1", "--first-seed", str(seed),
                 "--no-progress"]) == 0
    return held


def _evaluate(held):
    model = ContactFlowWorldModel.from_pretrained(MODELS_DIR / "demo_contactflow")
    return evaluate_carry({"cf": model}, carry_clips(held, 64, 64), steps=1, progress=False)


def test_evaluate_carry_scores_every_row_and_copying_frame_0_finds_the_unmoved_cube(tmp_path):
    held = _heldout(tmp_path, 1000)
    r = _evaluate(held)
    assert set(r["summary"]) == {"cf", "copy frame 0", "VAE round trip (cf)"}
    copy = r["per_clip"][0]["copy frame 0"]
    # the repeated real frame 0 always shows the cube (found in every visible frame) where it started,
    # so its centroid error is the cube's true displacement: large once it is lifted and carried
    assert copy["detection_rate"] == 1.0 and copy["centroid_error_px"] > 3.0
    out = tmp_path / "eval"
    assert main(["demo-model", "evaluate-carry", "--model", f"cf={MODELS_DIR / 'demo_contactflow'}",
                 "--heldout", f"panda={held}", "--out", str(out), "--steps", "1", "--no-progress"]) == 0
    saved = json.loads((out / "results.json").read_text())
    assert set(saved["panda"]["summary"]) == {"cf", "copy frame 0", "VAE round trip (cf)"}
    assert (out / "results.md").read_text().count("| cf |") == 2  # the carry table and the first-frame split
    fraction = saved["panda"]["per_clip"][0]["first_frame_object_fraction"]
    assert 0.0 <= fraction <= 1.5
    split = saved["panda"]["by_first_frame"]
    assert split["in view"]["clips"] + split["hidden"]["clips"] == 1


def test_first_frame_split_puts_each_clip_where_its_first_frame_puts_it():
    """A clip whose first frame hides the object (the model cannot know its colour) is scored apart."""
    from contactflow.demo.carry import FIRST_FRAME_IN_VIEW, by_first_frame

    def row(fraction, found, iou):
        return {"first_frame_object_fraction": fraction, "m": {"detection_rate": found, "iou": iou}}

    rows = [row(0.0, 0.0, 0.0), row(FIRST_FRAME_IN_VIEW - 0.01, 0.2, 0.1), row(FIRST_FRAME_IN_VIEW, 1.0, 0.6),
            row(0.9, 0.9, 0.5)]
    split = by_first_frame(rows, ["m"])
    assert split["in view"]["clips"] == 2 and split["hidden"]["clips"] == 2
    assert split["in view"]["m"]["detection_rate"]["value"] == 0.95
    assert split["hidden"]["m"]["iou"]["value"] == 0.05
    assert by_first_frame(rows[:1], ["m"])["in view"] == {"clips": 0}


def test_the_committed_codec_round_trip_passes_the_trackers_bar(tmp_path):
    """Issue 17 (1): on the codec's round trip of the truth the tracker finds the cube in >= 95% of
    frames within 2 px (the learned v1 VAE found it in 64%, 4.8 px off). One held-out clip."""
    r = _evaluate(_heldout(tmp_path, 1001))
    rt = r["per_clip"][0]["VAE round trip (cf)"]
    assert rt["n_visible"] >= 8
    assert rt["detection_rate"] >= 0.95 and rt["centroid_error_px"] <= 2.0, rt


def test_guidance_reaches_the_model_and_zero_guidance_is_the_model_without_control(tmp_path):
    """`--guidance g` is classifier-free guidance on the control: g = 0 leaves only the pass with the
    control zeroed, so it must score exactly as imagining the same clip from an all-zero control."""
    held = _heldout(tmp_path, 1002)
    model = ContactFlowWorldModel.from_pretrained(MODELS_DIR / "demo_contactflow")
    clips = carry_clips(held, 64, 64)
    unguided = evaluate_carry({"cf": model}, clips, steps=1, progress=False, vae_reference=False)
    zero = evaluate_carry({"cf": model}, clips, steps=1, progress=False, vae_reference=False, guidance=0.0)
    no_control = evaluate_carry({"cf": model}, [{**c, "control": c["control"] * 0} for c in clips], steps=1,
                                progress=False, vae_reference=False)
    assert zero["settings"]["guidance"] == 0.0 and unguided["settings"]["guidance"] == 1.0
    assert zero["per_clip"][0]["cf"] == no_control["per_clip"][0]["cf"]
    assert zero["per_clip"][0]["cf"] != unguided["per_clip"][0]["cf"]
    out = tmp_path / "eval"
    assert main(["demo-model", "evaluate-carry", "--model", f"cf={MODELS_DIR / 'demo_contactflow'}",
                 "--heldout", f"panda={held}", "--out", str(out), "--guidance", "2", "--no-progress"]) == 0
    assert json.loads((out / "results.json").read_text())["panda"]["settings"]["guidance"] == 2.0
    assert "guidance 2)" in (out / "results.md").read_text()


def test_demo_data_failure_rate_records_scripted_failures(tmp_path, capsys):
    from contactflow.data.readers.registry import open_dataset
    from contactflow.demo.scenes import generate_demo_data

    out = generate_demo_data(tmp_path / "fail", episodes=2, first_seed=8000, progress=False, failure_rate=1.0)
    episodes = list(open_dataset(out))
    assert len(episodes) == 2
    assert all(e.metadata["failure_mode"] != "none" and not e.success for e in episodes)
    assert main(["demo-model", "data", "--out", str(tmp_path / "bad"), "--episodes", "1", "--failure-rate", "1.5",
                 "--no-progress"]) != 0
    assert "--failure-rate" in capsys.readouterr().err
