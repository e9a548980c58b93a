"""`contactflow simulate`: clear errors for bad arguments; output reads back as the same episodes."""

import json

import numpy as np
import pytest

from contactflow.cli.main import main

TINY = ["--width", "32", "--height", "24", "--fps", "4", "--distractors", "0", "0"]


@pytest.mark.parametrize("extra, message", [
    (["--embodiment", "ur5"], "embodiment"),
    (["--objects", "teapot"], "objects"),
    (["--episodes", "0"], "episodes"),
    (["--failure-rate", "2"], "failure_rate"),
    (["--workers", "0"], "workers"),
])
def test_bad_arguments_exit_2_with_a_message(tmp_path, capsys, extra, message):
    args = ["simulate", "--out", str(tmp_path / "ds"), "--episodes", "1", *TINY, *extra]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "error" in err and message in err
    assert not (tmp_path / "ds").exists()


def test_unwritable_output_exits_2(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert main(["simulate", "--out", str(blocker / "ds"), "--episodes", "1", *TINY]) == 2
    assert "error" in capsys.readouterr().err


def test_simulated_dataset_reads_back_as_the_simulated_episode(tmp_path, capsys):
    from contactflow.data.lerobot import LeRobotDataset
    from contactflow.sim import SimConfig, episode_seed, simulate_episode

    out = tmp_path / "ds"
    assert main(["simulate", "--out", str(out), "--episodes", "1", "--objects", "lego", "--failure-rate", "0",
                 "--seed", "3", "--json", *TINY]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 1 and summary["frames"] == 21
    assert summary["successes"] + summary["failures"] == 1
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == 1 and info["total_frames"] == 21
    assert info["robot_type"] == "panda" and "observation.images.exterior" in info["features"]
    assert (out / "videos" / "observation.images.exterior" / "chunk-000" / "file-000.mp4").is_file()
    assert (out / "data" / "chunk-000" / "file-000.parquet").is_file()

    ds = LeRobotDataset(out)
    assert len(ds) == 1
    back = ds.load_episode(0)
    cfg = SimConfig(objects=("lego",), failure_rate=0.0, width=32, height=24, fps=4.0, distractors=(0, 0))
    direct = simulate_episode(cfg, episode_seed(3, 0), episode_id="sim_000000")
    assert back.episode_id == "sim_000000" and back.language == direct.language
    assert back.success == direct.success
    cam_b, cam_d = back.cameras["exterior"], direct.cameras["exterior"]
    np.testing.assert_allclose(cam_b.camera.K, cam_d.camera.K)
    np.testing.assert_allclose(cam_b.camera.T_world_cam, cam_d.camera.T_world_cam)
    np.testing.assert_array_equal(cam_b.segmentation.read_all(), cam_d.segmentation.read_all())
    np.testing.assert_allclose(cam_b.depth.read_all(), cam_d.depth.read_all(), equal_nan=True)
    assert cam_b.segmentation_labels == cam_d.segmentation_labels
    np.testing.assert_allclose(back.robot.joint_positions, direct.robot.joint_positions)
    for name in ("contact_patch", "contact_points"):
        np.testing.assert_allclose(back.ground_truth[name].points, direct.ground_truth[name].points)
        assert back.ground_truth[name].agents == direct.ground_truth[name].agents
    # video is lossy: compare loosely
    assert np.abs(cam_b.rgb.read_all().astype(int) - cam_d.rgb.read_all().astype(int)).mean() < 12


@pytest.mark.slow
@pytest.mark.parametrize("workers", [2, 3])
def test_two_workers_give_the_same_episodes_as_one(tiny_config, workers):
    from contactflow.sim.batch import simulate_many

    cfg = tiny_config(width=32, height=24, objects=("lego", "cube_small"), failure_rate=0.5, force_failure_mode=None)
    one = list(simulate_many(cfg, 4, seed=11, workers=1))
    two = list(simulate_many(cfg, 4, seed=11, workers=workers))  # this process and workers - 1 spawned ones
    assert [ep.episode_id for ep in two] == [f"sim_{i:06d}" for i in range(4)]
    for a, b in zip(one, two):
        assert a.episode_id == b.episode_id and a.metadata == b.metadata
        np.testing.assert_array_equal(a.cameras["exterior"].rgb.read_all(), b.cameras["exterior"].rgb.read_all())
        np.testing.assert_array_equal(a.ground_truth["contact_patch"].points, b.ground_truth["contact_patch"].points)
