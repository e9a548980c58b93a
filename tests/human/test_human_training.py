"""Human demonstrations as training data: a TACO / OakInk2 root opens as a dataset of camera views,
`contactflow extract` runs the human pipeline on it into the robot extraction's layout (flows/ +
masks/ = the rendered hands), and `train` reads it as a source, alone or mixed with a robot dataset.

The fixtures are NOT upstream-written files: tests/human_layouts.py writes the tiny synthetic grasp
(tests/human/conftest.py) in the layouts the readers document.
"""

import json

import numpy as np
import pytest

from contactflow.core.agent_masks import load_agent_masks
from contactflow.core.errors import MissingWeightsError, ValidationError
from contactflow.core.io import load_flow
from contactflow.data.readers.registry import detect_format, episode_length, open_dataset
from contactflow.extract.human.pipeline import HumanExtractionConfig, extract_human_episode
from contactflow.extract.robot.output import safe_name
from contactflow.model.configuration_train import TrainConfig
from contactflow.model.dataset import ClipDataConfig, ContactFlowClipDataset
from human_layouts import OAKINK2_SEQ, TACO_SEQUENCE, TACO_TRIPLET, second_camera, write_oakink2, write_taco

SERIALS = ("22070938", "22139905", "22139906")  # the third has a calibration but no video


@pytest.fixture(scope="module")
def human(tmp_path_factory, grasp_factory, tiny_mano):
    """A TACO root (two views with video, one without), an OakInk2 root (one view), the MANO
    folder (the tiny model saved as MANO_RIGHT.npz) and the grasp episode they were written from."""
    root = tmp_path_factory.mktemp("human")
    episode = grasp_factory(root, "right")
    cam = episode.cameras["exterior"].camera
    cams = {SERIALS[0]: cam, SERIALS[1]: second_camera(cam), SERIALS[2]: second_camera(cam)}
    taco = write_taco(root / "taco", episode, tiny_mano, cams, videos=SERIALS[:2])
    oak = write_oakink2(root / "oakink2", episode, tiny_mano, {"allocentric_top": cam})
    mano = root / "mano"
    mano.mkdir()
    tiny_mano.save_npz(mano / "MANO_RIGHT.npz")
    return {"taco": taco, "oakink2": oak, "mano": mano, "episode": episode, "root": root}


def _extract(root, out, mano, *extra):
    from contactflow.cli.main import main

    return main(["extract", "--dataset", str(root), "--out", str(out), "--mano-dir", str(mano), "--no-progress",
                 "--mesh-samples", "3000", *extra])


@pytest.fixture(scope="module")
def taco_extracted(human):
    out = human["root"] / "taco_cf"
    assert _extract(human["taco"], out, human["mano"]) == 0
    return out


def test_taco_and_oakink2_roots_open_as_one_episode_per_camera_view(human):
    assert detect_format(human["taco"]) == "taco" and detect_format(human["oakink2"]) == "oakink2"
    taco = open_dataset(human["taco"])
    want = [f"taco/{TACO_TRIPLET}/{TACO_SEQUENCE}/{s}" for s in SERIALS[:2]]
    assert taco.episode_ids == want
    assert taco.views_without_video == [f"taco/{TACO_TRIPLET}/{TACO_SEQUENCE}/{SERIALS[2]}"]
    T = human["episode"].num_frames
    for i, eid in enumerate(want):
        ep = taco.load_episode(eid)
        assert ep.episode_id == eid and list(ep.cameras) == [SERIALS[i]]
        assert episode_length(taco, i) == T == ep.num_frames
        assert ep.language == "push the box with the spoon" and set(ep.objects) == {"box"} and ep.robot is None
    oak = open_dataset(human["oakink2"])
    assert oak.episode_ids == [f"oakink2/{OAKINK2_SEQ}/allocentric_top"] and episode_length(oak, 0) == T
    with pytest.raises(ValidationError, match="TACO view ids"):
        taco.load_episode("taco/nope")


def test_extract_writes_the_robot_layout_with_the_hand_masks_as_agent_masks(human, taco_extracted, tiny_mano):
    taco = open_dataset(human["taco"])
    records = [json.loads(x) for x in (taco_extracted / "manifest.jsonl").read_text().splitlines()]
    assert [r["status"] for r in records] == ["done", "done"] and {r["embodiment"] for r in records} == {"human"}
    far = 3  # the hand is 5 cm away in the first frames (tests/human/conftest.py FAR_FRAMES)
    for i, eid in enumerate(taco.episode_ids):
        flow = load_flow(taco_extracted / "flows" / f"{safe_name(eid)}.cflow.safetensors")
        masks = load_agent_masks(taco_extracted / "masks" / f"{safe_name(eid)}.agentmask.npz")
        assert (taco_extracted / "qc" / f"{safe_name(eid)}.qc.json").is_file()
        ep = taco.load_episode(i)
        direct = extract_human_episode(ep, HumanExtractionConfig(mesh_samples=3000), mano={"right": tiny_mano},
                                       seed=i)
        np.testing.assert_array_equal(masks, direct.agent_masks)  # the command runs the pipeline as documented
        assert flow.num_points == direct.flow.num_points > 0 and flow.coordinate_frame == "camera"
        assert (flow.counts[:far] == 0).all() and (flow.counts[far:] > 0).all()
        # the hand masks line up with the hand in the decoded video (the calibration round-trips):
        # nearly every tan (hand) pixel is inside the mask
        rgb = np.stack([np.asarray(ep.cameras[SERIALS[i]].rgb[t]) for t in range(ep.num_frames)]).astype(int)
        tan = (np.abs(rgb - [215, 170, 130]).sum(-1) < 60)
        assert tan.sum() > 200 and (tan & masks).sum() / tan.sum() > 0.99  # a 3 px shift gives 0.84-0.87
        # and the mask is mostly hand or box pixels (amodal: the hand behind the box is masked too)
        blue = (np.abs(rgb - [40, 70, 200]).sum(-1) < 60)
        assert ((tan | blue) & masks).sum() / masks.sum() > 0.9


def test_extract_resumes_and_refuses_robot_flags_and_missing_mano(human, taco_extracted, tmp_path, capsys):
    from contactflow.cli.main import main

    assert _extract(human["taco"], taco_extracted, human["mano"], "--resume", "--json") == 0
    assert json.loads(capsys.readouterr().out)["processed_now"] == 0
    assert _extract(human["taco"], tmp_path / "scored", human["mano"], "--score") == 2
    assert "robot-pipeline settings" in capsys.readouterr().err
    assert _extract(human["taco"], tmp_path / "cam", human["mano"], "--camera", SERIALS[0]) == 2
    assert "every camera view" in capsys.readouterr().err
    rc = main(["extract", "--dataset", str(human["taco"]), "--out", str(tmp_path / "nomano"),
               "--mano-dir", str(tmp_path / "empty"), "--no-progress"])
    assert rc != 0 and "MANO" in capsys.readouterr().err
    assert not (tmp_path / "nomano" / "manifest.jsonl").exists()  # refused before any episode
    with pytest.raises(MissingWeightsError):
        from contactflow.extract.runner import ExtractJob, check_human_job

        check_human_job(ExtractJob(str(human["taco"]), str(tmp_path / "x"), pipeline="human",
                                   human=HumanExtractionConfig(mano_dir=str(tmp_path / "empty"))))


def test_oakink2_extraction_gives_the_same_contact_as_taco_for_the_same_demonstration(human, taco_extracted, tmp_path):
    out = tmp_path / "oak_cf"
    assert _extract(human["oakink2"], out, human["mano"]) == 0
    oak = open_dataset(human["oakink2"]).episode_ids[0]
    taco = open_dataset(human["taco"]).episode_ids[0]  # the same camera
    a = load_flow(out / "flows" / f"{safe_name(oak)}.cflow.safetensors")
    b = load_flow(taco_extracted / "flows" / f"{safe_name(taco)}.cflow.safetensors")
    np.testing.assert_array_equal(a.counts, b.counts)  # OakInk2's wrist translation converted, quaternions read
    np.testing.assert_allclose(a.points[:, :3], b.points[:, :3], atol=1e-5)
    ma = load_agent_masks(out / "masks" / f"{safe_name(oak)}.agentmask.npz")
    mb = load_agent_masks(taco_extracted / "masks" / f"{safe_name(taco)}.agentmask.npz")
    assert (ma != mb).mean() < 1e-3


def test_training_windows_of_a_human_source_carry_its_flow_hand_masks_and_prompt(human, taco_extracted):
    cfg = ClipDataConfig(source=str(human["taco"]), flow_dir=str(taco_extracted), num_frames=5, window_stride=5,
                         height=32, width=32)
    ds = ContactFlowClipDataset(cfg)
    assert len(ds) == 4 and ds.source_fps == 30.0  # 2 views x windows starting at frames 0 and 5
    masks = load_agent_masks(taco_extracted / "masks" / f"{safe_name(ds.episode_ids[0])}.agentmask.npz")
    item, window = ds[1], ds.window(1)  # frames 5..9: in contact
    assert item["prompt"] == "push the box with the spoon"
    stream = window["episode"].cameras[SERIALS[0]]
    rgb = np.stack([np.asarray(stream.rgb[t]) for t in range(5, 10)])
    expected = ds.processor.window(rgb, stream.camera, window["flow"], masks[5:10])["agent_mask"]
    np.testing.assert_array_equal(item["agent_mask"].numpy() > 0, expected)
    assert float(item["agent_mask"].sum()) > 0
    assert (item["control"][6].flatten(1).amax(1) > 0).all()  # every frame has contact points (w channel)
    ds.warm()
    assert ds.mask_sources == {"extraction masks": 4} and "human" in ds.checkpoint_processor().config.train_embodiments


def test_a_human_source_without_masks_is_an_error_unless_no_agent_mask(human, taco_extracted, tmp_path):
    flows_only = tmp_path / "flows_only"
    (flows_only / "flows").mkdir(parents=True)
    for f in (taco_extracted / "flows").iterdir():
        (flows_only / "flows" / f.name).write_bytes(f.read_bytes())
    cfg = ClipDataConfig(source=str(human["taco"]), flow_dir=str(flows_only), num_frames=5, window_stride=5,
                         height=32, width=32)
    with pytest.raises(ValidationError, match="--no-agent-mask"):
        ContactFlowClipDataset(cfg)[0]
    import dataclasses

    unmasked = ContactFlowClipDataset(dataclasses.replace(cfg, no_agent_mask=True))
    assert float(unmasked[0]["agent_mask"].sum()) == 0.0
    with pytest.raises(ValidationError, match="contact_patch"):  # no flow_dir: human data has no ground truth
        ContactFlowClipDataset(dataclasses.replace(cfg, flow_dir=None, no_agent_mask=True))[0]


def test_train_mixes_a_robot_and_a_human_source_by_weight(human, taco_extracted, synthetic_dataset, tmp_path, capsys):
    from contactflow.cli.main import main

    run = tmp_path / "run"
    rc = main(["train", "tiny", "--data", str(synthetic_dataset), "--data", str(human["taco"]),
               "--flow-dir", "none", "--flow-dir", str(taco_extracted), "--mix", "0.7,0.3", "--max-steps", "2",
               "--batch-size", "2", "--output", str(run), "--set", "data.num_frames=5", "--set", "data.frame_stride=1",
               "--set", "log_with=\"none\"",
               "--set", "data.camera=\"exterior\"", "--json"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert f"source {human['taco']}: weight 0.300, 2 windows from 2 episodes, flows from {taco_extracted}" in printed
    assert "weight 0.700" in printed
    assert f"agent masks of {human['taco']}: extraction masks (2 windows)" in printed
    assert f"agent masks of {synthetic_dataset}: segmentation" in printed
    saved = json.loads((run / "train_config.json").read_text())
    assert saved["mix"] == [0.7, 0.3] and saved["extra_sources"] == [{"source": str(human["taco"]),
                                                                      "flow_dir": str(taco_extracted)}]
    assert saved["data"]["camera"] == "exterior"  # the robot source's camera; the human one keeps its own views
    final = json.loads((run / "final" / "processor_config.json").read_text())
    assert "human" in final["train_embodiments"]  # the checkpoint knows it saw hands


def test_the_yaml_mix_and_mismatched_weights(human, taco_extracted, synthetic_dataset, tmp_path, capsys):
    from contactflow.cli.main import main

    pytest.importorskip("yaml")
    cfg = tmp_path / "mix.yaml"
    cfg.write_text(f"preset: tiny\nmax_steps: 1\nbatch_size: 2\nlog_with: none\noutput_dir: {tmp_path / 'yrun'}\n"
                   f"data:\n  source: {synthetic_dataset}\n  num_frames: 5\n  frame_stride: 1\n"
                   f"extra_sources:\n  - source: {human['taco']}\n    flow_dir: {taco_extracted}\nmix: [1, 3]\n")
    assert main(["train", str(cfg), "--json"]) == 0
    assert "weight 0.750" in capsys.readouterr().out
    config = TrainConfig.load(str(cfg))
    assert config.mix_weights() == [0.25, 0.75]
    human_cfg = config.source_configs()[1]
    assert human_cfg.num_frames == 5 and human_cfg.camera is None and human_cfg.flow_dir == str(taco_extracted)
    rc = main(["train", "tiny", "--data", str(synthetic_dataset), "--data", str(human["taco"]), "--mix", "0.7",
               "--output", str(tmp_path / "bad")])
    assert rc == 2 and "'--mix': expected one weight per --data source (2)" in capsys.readouterr().err
    for bad in ([0.5, 0.3, 0.2], [1.0, -1.0], [0.0, 0.0]):
        with pytest.raises(ValidationError, match="mix"):
            TrainConfig.from_dict({"preset": "tiny", "data": {"source": "a"}, "extra_sources": [{"source": "b"}],
                                   "mix": bad})


def test_a_source_without_masks_fails_before_the_model_loads(human, taco_extracted, synthetic_dataset, tmp_path,
                                                             monkeypatch):
    import contactflow.model.train as train_module

    def no_model(config):
        raise AssertionError("the model was loaded before the data were checked")

    monkeypatch.setattr(train_module, "load_model", no_model)
    flows_only = tmp_path / "flows_only"
    (flows_only / "flows").mkdir(parents=True)
    for f in (taco_extracted / "flows").iterdir():
        (flows_only / "flows" / f.name).write_bytes(f.read_bytes())
    config = TrainConfig.from_dict({"preset": "tiny", "log_with": "none", "output_dir": str(tmp_path / "run"),
                                    "data": {"source": str(synthetic_dataset), "num_frames": 5, "frame_stride": 1},
                                    "extra_sources": [{"source": str(human["taco"]), "flow_dir": str(flows_only)}]})
    with pytest.raises(ValidationError, match="--no-agent-mask"):
        train_module.train(config, progress=False)
