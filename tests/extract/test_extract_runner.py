"""The parallel, resumable runner and `contactflow extract`."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import handmade
import numpy as np
import pytest

from contactflow.core.atomic import Manifest
from contactflow.core.errors import ValidationError
from contactflow.core.io import load_flow
from contactflow.extract.robot.output import load_agent_masks
from contactflow.extract.runner import ExtractJob, run_extraction


def _done(out):
    return [r for r in Manifest(Path(out) / "manifest.jsonl").records() if r["status"] == "done"]


def test_run_writes_loadable_outputs_and_a_manifest(handmade_dataset, tmp_path):
    out = tmp_path / "out"
    summary = run_extraction(ExtractJob(str(handmade_dataset), str(out), score=True), progress=False).to_dict()
    assert summary["status"] == {"done": 3}
    assert summary["score"]["gantry"]["f1_at_1cm"] >= 0.9 and "f1_at_5mm" in summary["score"]["gantry"]
    for rec in _done(out):
        flow = load_flow(rec["outputs"]["flow"])
        assert flow.num_frames == rec["frames"] and flow.num_points == rec["points"]
        masks = load_agent_masks(rec["outputs"]["agent_masks"])
        assert masks.shape == (rec["frames"], 120, 160) and masks.any()
        qc = json.loads(Path(rec["outputs"]["qc"]).read_text())
        assert qc["episode_id"] == rec["id"] and "score" in qc


def test_resume_finishes_the_rest_without_redoing_finished_episodes(handmade_dataset, tmp_path):
    out = tmp_path / "out"
    calls = []

    class Stop(Exception):
        pass

    def stop_after_first(rec):
        calls.append(rec["id"])
        raise Stop  # interrupt the run right after the first episode is recorded

    with pytest.raises(Stop):
        run_extraction(ExtractJob(str(handmade_dataset), str(out)), progress=False, on_record=stop_after_first)
    first = _done(out)
    assert len(first) == 1
    mtime = Path(first[0]["outputs"]["flow"]).stat().st_mtime_ns
    with pytest.raises(ValidationError, match="--resume"):
        run_extraction(ExtractJob(str(handmade_dataset), str(out)), progress=False)
    summary = run_extraction(ExtractJob(str(handmade_dataset), str(out)), resume=True, progress=False)
    assert summary.processed_now == 2
    assert sorted(r["id"] for r in _done(out)) == ["hm-0", "hm-1", "hm-2"]
    assert Path(first[0]["outputs"]["flow"]).stat().st_mtime_ns == mtime  # not redone
    assert run_extraction(ExtractJob(str(handmade_dataset), str(out)), resume=True, progress=False).processed_now == 0


def test_an_error_in_one_episode_is_recorded_and_the_run_goes_on(handmade_dataset, tmp_path):
    out = tmp_path / "out"
    s = run_extraction(ExtractJob(str(handmade_dataset), str(out), backends=handmade.raising_backends),
                       progress=False).to_dict()
    assert s["status"] == {"done": 2, "failed": 1}
    failed = [r for r in Manifest(out / "manifest.jsonl").records() if r["status"] == "failed"]
    assert failed[0]["id"] == "hm-1" and "exploded" in failed[0]["detail"]
    # a resume retries the failed episode (now with working backends)
    s2 = run_extraction(ExtractJob(str(handmade_dataset), str(out), backends=handmade.gantry_backends),
                        resume=True, progress=False)
    assert s2.processed_now == 1 and s2.to_dict()["status"] == {"done": 3}


def test_a_dead_worker_process_is_recorded_and_the_others_finish(handmade_dataset, tmp_path):
    out = tmp_path / "out"
    s = run_extraction(ExtractJob(str(handmade_dataset), str(out), backends=handmade.dying_backends), workers=2,
                       progress=False).to_dict()
    assert s["status"] == {"done": 2, "failed": 1}
    rec = [r for r in Manifest(out / "manifest.jsonl").records() if r["status"] == "failed"][0]
    assert rec["id"] == "hm-1" and rec["reason"] == "worker_died"


def test_bad_episodes_are_skipped_with_their_reason(tmp_path, robot_dir):
    import dataclasses

    from contactflow.data.lerobot import write_dataset

    good = handmade.make_episode(robot_dir, episode_id="good")
    never = handmade.make_episode(robot_dir, episode_id="never_closes")
    never = dataclasses.replace(never, robot=dataclasses.replace(never.robot, gripper_state=np.zeros(never.num_frames)))
    root = tmp_path / "ds"
    write_dataset(root, [good, never], fps=10.0)
    from contactflow.extract.robot import RobotExtractionConfig

    job = ExtractJob(str(root), str(tmp_path / "out"), config=RobotExtractionConfig(open_contact=False))
    s = run_extraction(job, progress=False).to_dict()
    assert s["status"] == {"done": 1, "skipped": 1}
    assert s["not_done"] == {"skipped:gripper_never_closes": 1}
    qc = json.loads((tmp_path / "out" / "qc" / "never_closes.qc.json").read_text())
    assert qc["reason"] == "gripper_never_closes"


@pytest.mark.slow
def test_kill_9_mid_run_then_resume_finishes_without_corrupt_outputs(handmade_dataset, tmp_path, robot_dir):
    out = tmp_path / "out"
    here, urdf = str(Path(__file__).parent), str(robot_dir / "gantry.urdf")
    code = (f"import sys; sys.path.insert(0, {here!r}); import handmade; handmade.ensure_registered({urdf!r}); "
            "from contactflow.cli.main import main; sys.exit(main(sys.argv[1:]))")
    args = [sys.executable, "-c", code, "extract", "--dataset", str(handmade_dataset), "--out", str(out),
            "--no-progress"]
    proc = subprocess.Popen(args + ["--workers", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    manifest = out / "manifest.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline and not (manifest.exists() and manifest.read_text().count("\n") >= 1):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before = len(Manifest(manifest).records())
    assert 1 <= n_before <= 3
    res = subprocess.run(args + ["--resume", "--json"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["status"] == {"done": 3} and summary["processed_now"] == 3 - n_before
    ids = [r["id"] for r in Manifest(manifest).records()]
    assert sorted(ids) == ["hm-0", "hm-1", "hm-2"]  # each exactly once: nothing redone
    for r in _done(out):  # every listed output is complete (a kill leaves at most stray *.tmp-* files)
        load_flow(r["outputs"]["flow"])
        load_agent_masks(r["outputs"]["agent_masks"])


@pytest.mark.slow
def test_ray_tasks_on_a_local_ray_with_two_cpus(handmade_dataset, tmp_path, monkeypatch):
    # Ray workers import the backends factory by module name: let them find tests/extract
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    out = tmp_path / "out"
    s = run_extraction(ExtractJob(str(handmade_dataset), str(out), backends=handmade.gantry_backends),
                       workers=2, ray_address="local", progress=False).to_dict()
    # once (1 of ~5 full runs, under xdist) one episode came back skipped: say why if it happens again
    records = Manifest(out / "manifest.jsonl").records()
    others = [(r["id"], r["status"], r.get("reason"), r.get("detail")) for r in records if r["status"] != "done"]
    assert s["status"] == {"done": 3}, others
    assert sorted(r["id"] for r in _done(out)) == ["hm-0", "hm-1", "hm-2"]


def test_estimated_depth_is_never_the_datasets_depth_in_disguise(handmade_dataset, tmp_path):
    pytest.importorskip("cv2")
    out = tmp_path / "out"  # the hand-made episodes have depth but no stereo pair
    summary = run_extraction(ExtractJob(str(handmade_dataset), str(out), depth="sgbm", limit=1),
                             progress=False).to_dict()
    assert summary["status"] == {"skipped": 1}
    rec = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()][0]
    assert rec["reason"] == "missing_depth" and "--stereo-baseline" in rec["detail"]


def test_the_depth_gate_flag_is_a_fraction(handmade_dataset, tmp_path, capsys):
    from contactflow.cli.main import main

    rc = main(["extract", "--dataset", str(handmade_dataset), "--out", str(tmp_path / "o"),
               "--max-invalid-depth", "50"])
    assert rc != 0 and "--max-invalid-depth" in capsys.readouterr().err
