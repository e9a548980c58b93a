"""`contactflow render` and `contactflow info` on contact flow files."""

import json

import numpy as np
import pytest

from contactflow.cli.main import main
from contactflow.core.camera import Camera
from contactflow.core.flow import ContactFlow
from contactflow.core.io import save_flow
from contactflow.core.video import read_video, write_video
from contactflow.data.episode import CameraStream, Episode
from contactflow.data.lerobot import write_dataset


@pytest.fixture
def flow_file(tmp_path):
    cam = Camera.from_fov(64, 48, 60.0)
    pos = np.zeros((5, 3, 3))
    for t in range(5):
        pos[t] = [[0.01 * t, 0.0, 1.0], [0.05, 0.01 * t, 1.0], [-0.05, 0.0, 1.2]]
    flow = ContactFlow.from_tracks(pos, np.ones((5, 3), bool), 8.0, camera=cam, agents=("gripper/left_finger",))
    return save_flow(tmp_path / "clip.cflow.safetensors", flow)


def test_render_on_black_writes_mp4_gif_and_rrd(tmp_path, flow_file, capsys):
    out = tmp_path / "out" / "render.mp4"
    rc = main(["render", str(flow_file), "--out", str(out), "--gif", "--rrd", str(tmp_path / "r.rrd"),
               "--mode", "trail", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 5 and summary["size"] == [64, 48]
    video = read_video(out)
    assert video.shape == (5, 48, 64, 3)
    assert video[0].max() > 150  # the red contact is drawn on black
    assert (tmp_path / "out" / "render.gif").is_file() and (tmp_path / "r.rrd").is_file()


def test_render_over_an_rgb_video_uses_its_first_frames(tmp_path, flow_file):
    rgb = np.full((7, 96, 128, 3), 90, np.uint8)
    write_video(tmp_path / "rgb.mp4", rgb, 8)
    out = tmp_path / "over.mp4"
    assert main(["render", str(flow_file), "--out", str(out), "--rgb", str(tmp_path / "rgb.mp4")]) == 0
    video = read_video(out)
    assert video.shape == (5, 96, 128, 3)
    assert np.median(video) == pytest.approx(90, abs=3)


def test_render_rejects_an_rgb_video_that_is_too_short(tmp_path, flow_file, capsys):
    write_video(tmp_path / "short.mp4", np.zeros((2, 48, 64, 3), np.uint8), 8)
    rc = main(["render", str(flow_file), "--out", str(tmp_path / "x.mp4"), "--rgb", str(tmp_path / "short.mp4")])
    assert rc == 2 and "at least 5 frames" in capsys.readouterr().err
    assert not (tmp_path / "x.mp4").exists()


def test_info_prints_flow_stats_and_camera(flow_file, capsys):
    assert main(["info", str(flow_file), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["kind"] == "contact_flow"
    assert summary["stats"]["frames"] == 5 and summary["stats"]["points"] == 15
    assert summary["camera"]["width"] == 64 and summary["agents"] == ["gripper/left_finger"]
    assert main(["info", str(flow_file)]) == 0
    text = capsys.readouterr().out
    assert "15 points" in text and "64x48" in text


def test_info_on_a_foreign_file_or_plain_folder_is_an_error(tmp_path, capsys):
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"hello world, not a contact flow file")
    assert main(["info", str(junk)]) == 2
    assert "junk.bin" in capsys.readouterr().err
    assert main(["info", str(tmp_path)]) == 2
    assert "LeRobot" in capsys.readouterr().err


@pytest.fixture
def dataset(tmp_path):
    """A two-episode LeRobot dataset written by the data package."""

    cam = Camera.from_fov(32, 24, 60.0)
    T = 5
    episodes = []
    for i in range(2):
        rgb = np.full((T, 24, 32, 3), 60 + 60 * i, np.uint8)
        gt = ContactFlow.from_tracks(np.tile([[[0.0, 0.0, 1.0]]], (T, 1, 1)), np.ones((T, 1), bool), 10.0,
                                     camera=cam)
        episodes.append(Episode(f"ep_{i}", 10.0, "push the cube", {"exterior": CameraStream("exterior", cam, rgb)},
                                ground_truth={"contact_points": gt}, timestamps=np.arange(T) / 10.0))
    root = tmp_path / "ds"
    write_dataset(root, episodes, fps=10.0)
    return root


def test_info_summarizes_a_lerobot_dataset_and_one_episode(dataset, capsys):
    assert main(["info", str(dataset), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["kind"] == "dataset" and summary["episodes"] == 2
    assert main(["info", str(dataset), "--episode", "1", "--json"]) == 0
    ep = json.loads(capsys.readouterr().out)
    assert ep["kind"] == "episode" and ep["frames"] == 5
    assert ep["ground_truth"]["contact_points"]["points"] == 5
    assert main(["info", str(dataset)]) == 0
    assert "2 episodes" in capsys.readouterr().out


def test_render_over_a_dataset_episode_camera(tmp_path, dataset, flow_file):
    out = tmp_path / "ep.mp4"
    assert main(["render", str(flow_file), "--out", str(out), "--rgb", str(dataset), "--episode", "1"]) == 0
    video = read_video(out)
    assert video.shape == (5, 24, 32, 3)
    assert np.median(video) == pytest.approx(120, abs=4)  # episode 1's frames, not episode 0's
