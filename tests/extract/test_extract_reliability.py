"""Attack suite, part 3: extraction on damaged datasets (each damage skipped per episode with its
reason, exit 3 unless --allow-skips), resume that verifies (another dataset, deleted or changed
outputs, restored inputs), one writer per --out, and workers that die with their parent."""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import handmade
import numpy as np
import pytest

from contactflow.core.atomic import Manifest, OutputError
from contactflow.core.errors import ValidationError
from contactflow.core.io import load_flow
from contactflow.core.locking import OutputLock
from contactflow.extract import runner
from contactflow.extract.runner import ExtractJob, run_extraction
from procs import alive, children

EP1 = "contactflow/episode_000001/"
VIDEO = "videos/observation.images.exterior/chunk-000/file-000.mp4"


def _truncate(rel):
    def damage(root):
        p = root / rel
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return damage


def _garbage(rel):
    def damage(root):
        (root / rel).write_bytes(b"\x00not this format\xff" * 8)
    return damage


def _delete(rel):
    return lambda root: (root / rel).unlink()


DAMAGE = {  # name -> (damage, episodes hit)
    "truncated arrays": (_truncate(EP1 + "arrays.safetensors"), ["hm-1"]),
    "garbage calibration.json": (_garbage(EP1 + "calibration.json"), ["hm-1"]),
    "garbage episode.json": (_garbage(EP1 + "episode.json"), ["hm-1"]),
    "truncated depth": (_truncate(EP1 + "depth/exterior.npz"), ["hm-1"]),
    "missing depth": (_delete(EP1 + "depth/exterior.npz"), ["hm-1"]),
    "garbage segmentation": (_garbage(EP1 + "segmentation/exterior.npz"), ["hm-1"]),
    "truncated segmentation": (_truncate(EP1 + "segmentation/exterior.npz"), ["hm-1"]),
    "truncated parquet": (_truncate("data/chunk-000/file-000.parquet"), ["hm-0", "hm-1", "hm-2"]),
    "garbage parquet": (_garbage("data/chunk-000/file-000.parquet"), ["hm-0", "hm-1", "hm-2"]),
    "truncated mp4": (_truncate(VIDEO), ["hm-0", "hm-1", "hm-2"]),
    "garbage mp4": (_garbage(VIDEO), ["hm-0", "hm-1", "hm-2"]),
}


def _copy(src, dst):
    shutil.copytree(src, dst)
    runner._DATASETS.clear()
    return dst


def _job(root, out, **kw):
    return ExtractJob(str(root), str(out), backends=handmade.gantry_backends, **kw)


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_each_damage_is_skipped_per_episode_with_its_reason(handmade_dataset, tmp_path, kind):
    damage, hit = DAMAGE[kind]
    root = _copy(handmade_dataset, tmp_path / "ds")
    damage(root)
    s = run_extraction(_job(root, tmp_path / "out"), progress=False).to_dict()
    assert s["status"] == {"skipped": len(hit), **({"done": 3 - len(hit)} if len(hit) < 3 else {})}
    assert sorted(i["id"] for i in s["items"]) == hit
    assert all(i["reason"] == "unreadable" and str(root) in i["detail"] for i in s["items"])


def test_cli_exits_3_on_skips_unless_allow_skips(handmade_dataset, tmp_path, robot_dir, capsys):
    from contactflow.cli.main import main

    handmade.ensure_registered(str(robot_dir / "gantry.urdf"))
    root = _copy(handmade_dataset, tmp_path / "ds")
    _truncate(EP1 + "depth/exterior.npz")(root)
    assert main(["extract", "--dataset", str(root), "--out", str(tmp_path / "a"), "--no-progress"]) == 3
    out = capsys.readouterr()
    assert "skipped hm-1: unreadable:" in out.out and "--allow-skips" in out.err
    assert main(["extract", "--dataset", str(root), "--out", str(tmp_path / "b"), "--no-progress",
                 "--allow-skips", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["items"] == [{"id": "hm-1", "status": "skipped", "reason": "unreadable",
                           "detail": s["items"][0]["detail"]}] and "depth" in s["items"][0]["detail"]


def test_resume_redoes_missing_changed_and_restored_and_refuses_another_dataset(handmade_dataset, tmp_path,
                                                                             robot_dir):
    root = _copy(handmade_dataset, tmp_path / "ds")
    out = tmp_path / "out"
    depth = root / EP1 / "depth/exterior.npz"
    good_depth = depth.read_bytes()
    _truncate(EP1 + "depth/exterior.npz")(root)
    s = run_extraction(_job(root, out), progress=False)
    assert s.to_dict()["status"] == {"done": 2, "skipped": 1}
    flows = {r["id"]: r["outputs"]["flow"] for r in s.records if r["status"] == "done"}
    reference = load_flow(flows["hm-2"]).points.copy()
    Path(flows["hm-0"]).unlink()                                  # a deleted output
    with open(flows["hm-2"], "r+b") as f:                           # a changed output
        f.seek(200)
        f.write(b"\x00\x01\x02\x03")
    depth.write_bytes(good_depth)                                   # the damaged input restored
    s = run_extraction(_job(root, out), resume=True, progress=False)
    why = {r["id"]: r["why"] for r in s.redone}
    assert set(why) == {"hm-0", "hm-1", "hm-2"}
    assert "missing" in why["hm-0"] and "changed" in why["hm-2"] and "retried" in why["hm-1"]
    assert s.processed_now == 3 and s.to_dict()["status"] == {"done": 3}
    assert np.array_equal(load_flow(flows["hm-2"]).points, reference)
    again = run_extraction(_job(root, out), resume=True, progress=False)
    assert again.processed_now == 0 and again.redone == []
    # another dataset's output is refused, the manifest untouched
    other = tmp_path / "other"
    from contactflow.data.lerobot import write_dataset

    write_dataset(other, [handmade.make_episode(robot_dir, episode_id="zz-0")], fps=10.0)
    n = len(Manifest(out / "manifest.jsonl").records())
    with pytest.raises(ValidationError, match="another dataset"):
        run_extraction(_job(other, out), resume=True, progress=False)
    assert len(Manifest(out / "manifest.jsonl").records()) == n


def test_records_of_an_older_version_are_redone(handmade_dataset, tmp_path):
    out = tmp_path / "out"
    run_extraction(_job(handmade_dataset, out), progress=False)
    m = out / "manifest.jsonl"
    recs = [json.loads(x) for x in m.read_text().splitlines()]
    m.write_text("".join(json.dumps({k: v for k, v in r.items() if k not in ("dataset", "checksums")}) + "\n"
                         for r in recs))
    s = run_extraction(_job(handmade_dataset, out), resume=True, progress=False)
    assert s.processed_now == 3 and all("fingerprint" in r["why"] for r in s.redone)


def test_a_second_writer_on_the_same_out_is_refused(handmade_dataset, tmp_path):
    out = tmp_path / "out"
    with OutputLock(out):
        with pytest.raises(OutputError, match="another contactflow process"):
            run_extraction(_job(handmade_dataset, out), resume=True, progress=False)
    assert not (out / "manifest.jsonl").exists()


def test_a_lock_of_a_killed_process_does_not_block(tmp_path):
    code = f"from contactflow.core.locking import OutputLock; import time; OutputLock({str(tmp_path)!r}).acquire(); " \
           "print('locked', flush=True); time.sleep(60)"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    with pytest.raises(OutputError, match=f"pid {proc.pid}"):
        OutputLock(tmp_path).acquire()
    proc.kill()
    proc.wait()
    OutputLock(tmp_path).acquire().release()


# ---------------------------------------------------------------- workers die with the parent
DRIVER = textwrap.dedent('''
    import signal, sys
    sys.path[:0] = [{here!r}, {tmp!r}]
    import handmade, slowmod
    from contactflow.cli.main import _raise_terminated
    from contactflow.core.errors import TerminatedError
    from contactflow.extract.runner import ExtractJob, run_extraction
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        run_extraction(ExtractJob({ds!r}, {out!r}, backends=slowmod.{backends}), workers={workers}, progress=False)
    except TerminatedError as exc:
        sys.exit(128 + exc.signum)
''')

SLOWMOD = textwrap.dedent('''
    import os, pathlib, time
    import handmade

    def slow_backends(episode):
        pathlib.Path({tmp!r}, "started-%d" % os.getpid()).touch()
        time.sleep(120)

    def marked_backends(episode):
        pathlib.Path({tmp!r}, "started-%d" % os.getpid()).touch()
        return handmade.gantry_backends(episode)
''')


def _driver(tmp_path, ds, out, backends="slow_backends", workers=2):
    (tmp_path / "slowmod.py").write_text(SLOWMOD.format(tmp=str(tmp_path)))
    code = DRIVER.format(here=str(Path(__file__).parent), tmp=str(tmp_path), ds=str(ds), out=str(out),
                         backends=backends, workers=workers)
    return subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))


def _wait_started(tmp_path, n, proc, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline and len(list(tmp_path.glob("started-*"))) < n:
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        time.sleep(0.05)
    return [int(p.name.split("-")[1]) for p in tmp_path.glob("started-*")]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_die_when_the_parent_is_killed(handmade_dataset, tmp_path, sig):
    out = tmp_path / "out"
    proc = _driver(tmp_path, handmade_dataset, out)
    workers = _wait_started(tmp_path, 2, proc)
    assert len(workers) == 2 and all(alive(w) for w in workers)
    everyone = set(children(proc.pid)) | set(workers)
    os.kill(proc.pid, sig)
    rc = proc.wait(timeout=30)
    deadline = time.time() + 10
    while time.time() < deadline and any(alive(p) for p in everyone):
        time.sleep(0.05)
    assert not [p for p in everyone if alive(p)], "orphaned worker processes"
    if sig == signal.SIGTERM:
        assert rc == 128 + signal.SIGTERM
        assert not list(out.rglob("*.tmp-*"))


@pytest.mark.slow
def test_sigterm_mid_run_then_resume_equals_an_uninterrupted_run(handmade_dataset, tmp_path):
    straight = run_extraction(_job(handmade_dataset, tmp_path / "straight"), progress=False)
    out = tmp_path / "out"
    proc = _driver(tmp_path, handmade_dataset, out, backends="marked_backends", workers=1)
    _wait_started(tmp_path, 1, proc)
    manifest = out / "manifest.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None and not (manifest.exists() and manifest.read_text()):
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGTERM)
    proc.wait(timeout=30)
    assert not list(out.rglob("*.tmp-*"))
    s = run_extraction(_job(handmade_dataset, out), resume=True, progress=False)
    assert s.to_dict()["status"] == {"done": 3}
    for r in straight.records:
        mine = {x["id"]: x for x in s.records}[r["id"]]
        a, b = load_flow(r["outputs"]["flow"]), load_flow(mine["outputs"]["flow"])
        assert np.array_equal(a.points, b.points) and a.num_frames == b.num_frames
        assert r["checksums"]["agent_masks"] == mine["checksums"]["agent_masks"]
