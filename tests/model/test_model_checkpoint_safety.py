"""Attack suite, part 2: training checkpoints load without running code, are complete or absent,
and `--resume latest` falls back to the newest complete one; kill -9 mid-run then resume equals
an uninterrupted run."""

import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from contactflow.core.errors import FileFormatError
from contactflow.model import train_state as ckpt
from contactflow.model.configuration_train import TrainConfig
from contactflow.model.dataset import ClipDataConfig
from contactflow.model.train import find_resume, train


def _config(root, out, **kw):
    data = ClipDataConfig(source=str(root), num_frames=9, window_stride=2, height=32, width=32)
    base = dict(preset="tiny", data=data, output_dir=str(out), max_steps=2, batch_size=2, checkpoint_every=1,
                keep_checkpoints=5, log_every=1, warmup_steps=0, learning_rate=1e-3)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def run2(synthetic_dataset, tmp_path_factory):
    """A 2-step run with checkpoints at steps 1 and 2 (copied per test)."""
    out = tmp_path_factory.mktemp("ck") / "run"
    train(_config(synthetic_dataset, out), progress=False)
    return out


@pytest.fixture()
def run(run2, tmp_path):
    import shutil

    shutil.copytree(run2, tmp_path / "run")
    return tmp_path / "run"


def test_state_round_trips_without_pickle(tmp_path):
    import numpy as np

    p = torch.nn.Parameter(torch.randn(3))
    opt = torch.optim.AdamW([p], lr=1e-3)
    p.grad = torch.ones(3)
    opt.step()
    state = {"opt": opt.state_dict(), "np": np.random.get_state(), "torch": torch.get_rng_state(),
             "nested": {3: (1.5, None, "x")}}
    files = ckpt.save_state(tmp_path, "s", state)
    assert sorted(files) == ["s.json", "s.safetensors"]
    back = ckpt.load_state(tmp_path, "s")
    assert back["nested"] == {3: (1.5, None, "x")}
    assert torch.equal(back["opt"]["state"][0]["exp_avg"], opt.state_dict()["state"][0]["exp_avg"])
    assert back["np"][0] == "MT19937" and (back["np"][1] == state["np"][1]).all()
    opt.load_state_dict(back["opt"])  # loads into a real optimizer


def test_a_checkpoint_holds_no_pickle_and_records_every_file(run):
    c = run / "checkpoint-2"
    assert not list(c.glob("*.pt"))
    state = json.loads((c / "state.json").read_text())
    assert set(state["files"]) == {p.name for p in c.iterdir()} - {"state.json"}
    assert ckpt.verify_checkpoint(c)["step"] == 2


def test_a_crafted_pickle_never_runs(run, tmp_path, synthetic_dataset):
    """An old-format checkpoint whose optimizer.pt would run code when unpickled is refused."""
    c = run / "checkpoint-2"
    for f in c.glob("optimizer.*"):
        f.unlink()
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    (c / "optimizer.pt").write_bytes(pickle.dumps({"state": Evil()}))
    state = json.loads((c / "state.json").read_text())
    state.pop("files")  # an old-format state.json lists no digests
    (c / "state.json").write_text(json.dumps(state))
    with pytest.raises(FileFormatError, match="cannot be read safely"):
        train(_config(synthetic_dataset, run, max_steps=3, resume=str(c)), progress=False)
    assert not marker.exists()


@pytest.mark.parametrize("victim", ["trainable.safetensors", "optimizer.safetensors", "optimizer.json",
                                    "rng_0.safetensors", "state.json"])
def test_a_truncated_file_is_a_one_line_error_and_latest_falls_back(run, victim, caplog):
    c2 = run / "checkpoint-2"
    data = (c2 / victim).read_bytes()
    (c2 / victim).write_bytes(data[: len(data) // 2])
    with pytest.raises(FileFormatError) as info:
        ckpt.verify_checkpoint(c2)
    assert "\n" not in str(info.value) and victim in str(info.value)
    chosen = find_resume(_config(run, run, resume="latest"))
    assert chosen == run / "checkpoint-1"
    assert "skipping incomplete checkpoint-2" in caplog.text and "resuming from checkpoint-1" in caplog.text


def test_a_partial_checkpoint_folder_is_never_picked_and_is_cleaned(run, synthetic_dataset):
    partial = run / ("checkpoint-3" + ckpt.PARTIAL_SUFFIX)
    partial.mkdir()
    (partial / "trainable.safetensors").write_bytes(b"half")
    assert find_resume(_config(run, run, resume="latest")) == run / "checkpoint-2"
    s = train(_config(synthetic_dataset, run, max_steps=3, resume="latest"), progress=False)
    assert s["steps"] == 3 and not partial.exists() and ckpt.verify_checkpoint(run / "checkpoint-3")


@pytest.mark.slow
def test_kill_9_mid_training_then_resume_equals_an_uninterrupted_run(synthetic_dataset, tmp_path):
    """`contactflow train` is killed with SIGKILL after its first checkpoint; resuming from the
    latest then finishes, and the final trainable weights equal those of a run that was never stopped."""
    from safetensors.torch import load_file

    steps = 4
    straight = tmp_path / "straight"
    train(_config(synthetic_dataset, straight, max_steps=steps, checkpoint_every=2), progress=False)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "contactflow.cli.main", "train", "tiny", "--data", str(synthetic_dataset),
           "--output", str(out), "--max-steps", str(steps), "--lr", "1e-3", "--batch-size", "2", "--json",
           "--set", "data.num_frames=9", "--set", "data.window_stride=2", "--set", "data.height=32",
           "--set", "data.width=32", "--set", "checkpoint_every=2", "--set", "keep_checkpoints=5",
           "--set", "warmup_steps=0", "--set", "log_every=1"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "checkpoint-2" / "state.json").exists():
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "final").exists() or proc.returncode == 0
    assert ckpt.checkpoints(out), "killed before its first checkpoint"
    resumed = train(_config(synthetic_dataset, out, max_steps=steps, checkpoint_every=2, resume="latest"),
                    progress=False)  # the resume runs in-process: one interpreter start less
    assert resumed["steps"] == steps
    a = load_file(str(straight / f"checkpoint-{steps}" / "trainable.safetensors"))
    b = load_file(str(out / f"checkpoint-{steps}" / "trainable.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not list(Path(out).glob("*.tmp-*"))
