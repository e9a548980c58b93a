"""`contactflow train` and `contactflow imagine` end to end on the tiny preset."""

import json

import pytest

from contactflow.cli.main import main
from contactflow.core.errors import ValidationError


def test_train_then_imagine_from_an_episode_writes_videos(synthetic_dataset, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["train", "tiny", "--data", str(synthetic_dataset), "--output", str(out), "--max-steps", "2",
               "--batch-size", "2", "--set", "data.num_frames=9", "--set", "data.height=32", "--set", "data.width=32",
               "--set", "checkpoint_every=0", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["steps"] == 2 and (out / "final" / "contactflow.json").is_file()
    rc = main(["imagine", "--model", str(out / "final"), "--first-frame", str(synthetic_dataset), "--episode", "0",
               "--frames", "9", "--steps", "2", "--out", str(tmp_path / "imag"), "--json"])
    assert rc == 0
    assert (tmp_path / "imag" / "imagined.mp4").stat().st_size > 0
    assert (tmp_path / "imag" / "side_by_side.mp4").stat().st_size > 0


def test_train_with_an_unknown_override_exits_with_a_message(synthetic_dataset, tmp_path, capsys):
    rc = main(["train", "tiny", "--data", str(synthetic_dataset), "--set", "data.hieght=32"])
    assert rc == 2 and "hieght" in capsys.readouterr().err


def test_precomputed_latents_are_written_once_and_used_for_training(synthetic_dataset, tmp_path, capsys):
    latents = tmp_path / "latents"
    rc = main(["train", "tiny", "--data", str(synthetic_dataset), "--output", str(tmp_path / "run"),
               "--max-steps", "1", "--batch-size", "2", "--set", "data.num_frames=9", "--set", "data.height=32",
               "--set", "data.width=32", "--set", "checkpoint_every=0", "--precompute-latents", str(latents),
               "--json"])
    assert rc == 0
    assert (latents / "manifest.json").is_file() and len(list(latents.glob("*.safetensors"))) == 2
    # other data settings than the latents were made for are refused
    rc = main(["train", "tiny", "--data", str(synthetic_dataset), "--output", str(tmp_path / "run2"),
               "--max-steps", "1", "--set", "data.num_frames=9", "--set", "data.height=64", "--set", "data.width=64",
               "--set", f"data.latents_dir={latents}"])
    assert rc == 2 and "other data settings" in capsys.readouterr().err


def test_mixed_sources_train_on_one_latents_folder_each(synthetic_dataset, tmp_path, capsys):
    from contactflow.model.configuration_train import TrainConfig
    from contactflow.model.train import check_mixed_latents

    latents, run = tmp_path / "latents", tmp_path / "run"
    small = ["--set", "data.num_frames=9", "--set", "data.height=32", "--set", "data.width=32"]
    rc = main(["train", "tiny", "--data", str(synthetic_dataset), "--data", str(synthetic_dataset), "--mix", "0.5,0.5",
               "--output", str(run), "--max-steps", "1", "--batch-size", "2", *small, "--set", "checkpoint_every=0",
               "--set", "log_with=none", "--precompute-latents", str(latents), "--json"])
    assert rc == 0
    for k in (1, 2):
        folder = latents / f"source-{k}"
        assert (folder / "manifest.json").is_file() and len(list(folder.glob("*.safetensors"))) == 2
    saved = TrainConfig.load(str(run / "train_config.json"))
    assert [s.latents_dir for s in saved.source_configs()] == [str(latents / "source-1"), str(latents / "source-2")]
    # half the sources on latents and half on video cannot share a batch: refused, naming the source
    half = TrainConfig.from_dict({"preset": "tiny", "data": {"source": "a", "latents_dir": str(latents / "source-1")},
                                  "extra_sources": [{"source": "b"}]})
    with pytest.raises(ValidationError, match=r"none for extra_sources\[0\] \(b\)"):
        check_mixed_latents(half)
    shared = TrainConfig.from_dict({"preset": "tiny", "data": {"source": "a", "latents_dir": str(latents)},
                                    "extra_sources": [{"source": "b", "latents_dir": str(latents)}]})
    with pytest.raises(ValidationError, match="one folder per mixed source"):
        check_mixed_latents(shared)


def test_imagine_from_an_episode_by_demo_name_then_evaluate_with_one_more_command(synthetic_dataset, tmp_path,
                                                                                  capsys):
    # the committed demo model, by name; its 64x64 input is cut from the episode's 64x48 frames
    out = tmp_path / "imag"
    rc = main(["imagine", "--model", "demo_contactflow", "--first-frame", str(synthetic_dataset), "--episode", "0",
               "--frames", "9", "--steps", "1", "--out", str(out), "--json"])
    assert rc == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert "outside the training distribution" in captured.err and summary["out_of_distribution"]
    clip = "episode_syn_0_start0"
    assert (out / "pred" / f"{clip}.mp4").is_file() and (out / "gt" / f"{clip}.mp4").is_file()
    assert (out / "masks" / f"{clip}.agentmask.npz").is_file()
    rc = main(["evaluate", "--pred", str(out / "pred"), "--gt", str(out / "gt"), "--masks", str(out / "masks"),
               "--metrics", "psnr,ssim", "--out", str(tmp_path / "report.json"), "--json"])
    assert rc == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["masked"] and 5 < report["mean"]["psnr"] < 100 and report["clips"][clip]["num_frames"] == 8


def test_evaluate_resizes_the_ground_truth_to_the_prediction_only_when_asked(synthetic_dataset, tmp_path, capsys):
    import numpy as np

    from contactflow.core.video import write_video

    rng = np.random.default_rng(0)
    for sub in ("pred", "gt"):
        (tmp_path / sub).mkdir()
    gt = rng.integers(0, 256, (5, 48, 64, 3), dtype=np.uint8)
    write_video(tmp_path / "gt" / "c.mp4", gt, 8.0)
    write_video(tmp_path / "pred" / "c.mp4", gt[:, :32, :32], 8.0)
    args = ["evaluate", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--metrics", "psnr",
            "--out", str(tmp_path / "r.json")]
    assert main(args) == 2 and "--resize" in capsys.readouterr().err
    assert main(args + ["--resize"]) == 0
    err = capsys.readouterr().err
    assert "ground truth 64x48 -> 32x32" in err
    assert "64x48 -> 32x32" in json.loads((tmp_path / "r.json").read_text())["config"]["resized"]["c"]


def test_a_training_run_you_can_watch_logs_to_tensorboard_with_validation_rollouts(synthetic_dataset, tmp_path,
                                                                                  capsys):
    out = tmp_path / "run"
    rc = main(["train", "tiny", "--data", str(synthetic_dataset), "--output", str(out), "--max-steps", "2",
               "--batch-size", "1", "--set", "data.num_frames=9", "--set", "data.height=32", "--set",
               "data.width=32", "--set", "checkpoint_every=0", "--set", "log_every=1", "--set", "validate_every=2",
               "--set", "validation_steps=1", "--set", 'data.episodes=["syn_0"]', "--set",
               'validation_episodes=["syn_1"]', "--json"])
    assert rc == 0
    events = list((out / "tensorboard").rglob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0
    lines = [json.loads(x) for x in (out / "train_log.jsonl").read_text().splitlines()]
    val = [x for x in lines if "val_psnr_masked" in x]
    assert len(val) == 1 and val[0]["step"] == 2 and 0 < val[0]["val_psnr_masked"] <= 100
    assert list((out / "validation").glob("step0000002_clip0.mp4"))
    processor = json.loads((out / "final" / "processor_config.json").read_text())
    assert processor["height"] == 32 and processor["num_frames"] == 9 and processor["train_source_size"] == [64, 48]
    # validation episodes must be held out
    rc = main(["train", "tiny", "--data", str(synthetic_dataset), "--output", str(tmp_path / "bad"), "--max-steps",
               "1", "--set", "data.num_frames=9", "--set", "data.height=32", "--set", "data.width=32",
               "--set", "validate_every=1", "--set", 'validation_episodes=["syn_1"]'])
    assert rc == 2 and "in the training data" in capsys.readouterr().err
