"""Attack suite, part 1: bad flags and bad outputs of every verb give one line and exit 2, never a
traceback; unexpected errors a short message (exit 1); secrets never appear in messages."""

import errno
import json
import os

import numpy as np
import pytest

from contactflow.cli.main import main, one_line
from contactflow.core.camera import Camera
from contactflow.core.errors import redact
from contactflow.core.flow import ContactFlow
from contactflow.core.io import save_flow
from contactflow.data.episode import CameraStream, Episode

W, H, T = 48, 32, 9


def _episode(seed: int) -> Episode:
    """A pushed red square seen by a camera whose pose depends on ``seed`` (so flows of different
    episodes have different cameras)."""
    pose = np.eye(4)
    pose[0, 3] = 0.1 * seed
    cam = Camera.from_fov(W, H, 60.0, T_world_cam=pose)
    rgb = np.full((T, H, W, 3), 200, np.uint8)
    frames = []
    for t in range(T):
        x = 10 + t
        rgb[t, 10:16, x:x + 6] = (220, 30, 30)
        uv = np.stack([np.full(6, x, float), np.arange(10, 16, dtype=float)], 1)
        pts = cam.unproject(uv, np.full(6, 1.0))
        disp = np.tile([1 / cam.fx, 0.0, 0.0], (6, 1))
        frames.append(np.concatenate([pts, disp, np.full((6, 1), 0.9)], 1).astype(np.float32))
    flow = ContactFlow.from_frames(frames, fps=10.0, camera=cam, agents=("gripper/left_finger",),
                                   coordinate_frame="camera")
    stream = CameraStream("exterior", cam, rgb)
    return Episode(f"ep_{seed}", 10.0, language="push the cube", cameras={"exterior": stream},
                   ground_truth={"contact_patch": flow.to_world()})


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from contactflow.data.lerobot import write_dataset

    root = tmp_path_factory.mktemp("rel")
    eps = [_episode(0), _episode(1)]
    write_dataset(root / "ds", eps, fps=10.0)
    for e in eps:
        save_flow(root / "flows" / f"{e.episode_id}.cflow.safetensors", e.ground_truth["contact_patch"])
    (root / "a_file").write_text("x")
    (root / "a_dir").mkdir()
    (root / "garbage.png").write_bytes(b"\x89PNG garbage")
    return root


def _cases(r):
    ds, f0, f1 = str(r / "ds"), str(r / "flows" / "ep_0.cflow.safetensors"), str(r / "flows" / "ep_1.cflow.safetensors")
    a_file, a_dir, out = str(r / "a_file"), str(r / "a_dir"), str(r / "out_never")
    img = ["imagine", "--model", "tiny", "--first-frame", ds, "--out", out]
    tr = ["train", "tiny", "--data", ds, "--output", str(r / "tr_never")]
    bm = ["benchmark", "--model", "a=tiny", "--dataset", ds, "--out", out]
    return {
        "info episode out of range": ["info", ds, "--episode", "5"],
        "info negative episode": ["info", ds, "--episode", "-1"],
        "info unknown episode id": ["info", ds, "--episode", "nope"],
        "info missing path": ["info", str(r / "missing")],
        "render out is a folder": ["render", f0, "--out", a_dir],
        "render out under a file": ["render", f0, "--out", a_file + "/x.mp4"],
        "render huge splat radius": ["render", f0, "--out", str(r / "x.mp4"), "--splat-radius", "1000000000"],
        "render negative trail": ["render", f0, "--out", str(r / "x.mp4"), "--trail-length", "-3"],
        "render rgb episode out of range": ["render", f0, "--out", str(r / "x.mp4"), "--rgb", ds, "--episode", "9"],
        "imagine episode out of range": img + ["--episode", "9"],
        "imagine garbage first frame": ["imagine", "--model", "tiny", "--first-frame", str(r / "garbage.png"),
                                        "--flow", f0, "--out", out],
        "imagine missing first frame": ["imagine", "--model", "tiny", "--first-frame", str(r / "nope.png"),
                                        "--flow", f0, "--out", out],
        "imagine steps -1": img + ["--steps", "-1"],
        "imagine steps 0": img + ["--steps", "0"],
        "imagine guidance nan": img + ["--guidance", "nan"],
        "imagine guidance inf": img + ["--guidance", "inf"],
        "imagine frames 0": img + ["--frames", "0"],
        "imagine frames 6": img + ["--frames", "6"],
        "imagine seed -1": img + ["--seed", "-1"],
        "imagine huge splat": img + ["--splat-radius", "99999999"],
        "imagine start past the end": img + ["--start", "500"],
        "imagine flow of another camera": img + ["--episode", "0", "--flow", f1],
        "imagine out is a file": ["imagine", "--model", "tiny", "--first-frame", ds, "--out", a_file],
        "imagine unknown model": ["imagine", "--model", "nomodel", "--first-frame", ds, "--out", out],
        "simulate frames 0": ["simulate", "--out", out, "--episodes", "1", "--frames", "0"],
        "simulate frames huge": ["simulate", "--out", out, "--episodes", "1", "--frames", "100000000"],
        "simulate seed -1": ["simulate", "--out", out, "--episodes", "1", "--seed", "-1"],
        "simulate episodes 0": ["simulate", "--out", out, "--episodes", "0"],
        "simulate episodes huge": ["simulate", "--out", out, "--episodes", "10000000000"],
        "simulate workers 0": ["simulate", "--out", out, "--episodes", "1", "--workers", "0"],
        "simulate fps nan": ["simulate", "--out", out, "--episodes", "1", "--fps", "nan"],
        "simulate failure rate nan": ["simulate", "--out", out, "--episodes", "1", "--failure-rate", "nan"],
        "simulate huge width": ["simulate", "--out", out, "--episodes", "1", "--width", "100000"],
        "simulate out is a file": ["simulate", "--out", a_file, "--episodes", "1"],
        "simulate out is a dataset": ["simulate", "--out", ds, "--episodes", "1"],
        "simulate out unwritable": ["simulate", "--out", "/proc/contactflow_sim", "--episodes", "1"],
        "extract out is a file": ["extract", "--dataset", ds, "--out", a_file],
        "extract out unwritable": ["extract", "--dataset", ds, "--out", "/proc/contactflow_ex"],
        "extract missing dataset": ["extract", "--dataset", str(r / "nods"), "--out", out],
        "extract dataset is a file": ["extract", "--dataset", a_file, "--out", out],
        "extract workers 0": ["extract", "--dataset", ds, "--out", out, "--workers", "0"],
        "train lr nan": tr + ["--lr", "nan"],
        "train lr negative": tr + ["--lr", "-1"],
        "train seed -1": tr + ["--seed", "-1"],
        "train steps 0": tr + ["--max-steps", "0"],
        "train steps -1": tr + ["--max-steps", "-1"],
        "train time limit nan": tr + ["--time-limit", "nan"],
        "train set unknown field": tr + ["--set", "nope=1"],
        "train set lr nan": tr + ["--set", "learning_rate=NaN"],
        "train resume not a checkpoint": tr + ["--resume", a_dir],
        "train resume missing": tr + ["--resume", str(r / "missing_ckpt")],
        "train flow dir without flows": tr + ["--flow-dir", a_dir],
        "train flow dir missing": tr + ["--flow-dir", str(r / "missing_flows")],
        "train output is a file": ["train", "tiny", "--data", ds, "--output", a_file, "--max-steps", "1"],
        "train missing data": ["train", "tiny", "--data", str(r / "nods"), "--output", str(r / "tr2")],
        "benchmark duplicate model names": bm + ["--model", "a=tiny"],
        "benchmark empty model name": ["benchmark", "--model", "=tiny", "--dataset", ds, "--out", out],
        "benchmark empty checkpoint": ["benchmark", "--model", "a=", "--dataset", ds, "--out", out],
        "benchmark no equals sign": ["benchmark", "--model", "tiny", "--dataset", ds, "--out", out],
        "benchmark steps 0": bm + ["--steps", "0"],
        "benchmark frames 0": bm + ["--frames", "0"],
        "benchmark seed -1": bm + ["--seed", "-1"],
        "verify scenes 0": ["verify", "--scenes", "0"],
        "verify steps -1": ["verify", "--steps", "-1"],
        "verify seed -1": ["verify", "--seed", "-1"],
        "evaluate out is a folder": ["evaluate", "--pred", a_dir, "--gt", a_dir, "--out", a_dir],
        "evaluate missing pred": ["evaluate", "--pred", str(r / "nope"), "--gt", a_dir, "--out", str(r / "e.json")],
        "evaluate bootstrap -1": ["evaluate", "--pred", a_dir, "--gt", a_dir, "--out", str(r / "e.json"),
                                  "--bootstrap", "-1"],
        "evaluate fps nan": ["evaluate", "--pred", a_dir, "--gt", a_dir, "--out", str(r / "e.json"), "--fps", "nan"],
        "demo seed -1": ["demo", "--seed", "-1", "--out", out],
        "demo steps 0": ["demo", "--steps", "0", "--out", out],
        "demo episodes 0": ["demo", "--episodes", "0", "--out", out],
        "demo-model data episodes 0": ["demo-model", "data", "--out", out, "--episodes", "0"],
        "demo-model data out is a file": ["demo-model", "data", "--out", a_file, "--episodes", "1"],
        "preview contact huge width": ["preview", "contact", str(r / "p.png"), "--width", "100000"],
        "preview contact seed -1": ["preview", "contact", str(r / "p.png"), "--seed", "-1"],
        "study anticipate missing dataset": ["study", "anticipate", "--dataset", str(r / "nods")],
        "study invariance missing datasets": ["study", "invariance", "--dataset-a", str(r / "nods"), "--out-a", a_dir,
                                              "--dataset-b", str(r / "nods"), "--out-b", a_dir],
    }


CASE_NAMES = list(_cases(__import__("pathlib").Path("/x")))


@pytest.mark.parametrize("name", CASE_NAMES)
def test_a_bad_flag_or_output_gives_one_line_and_exit_2(world, name, capsys):
    argv = _cases(world)[name]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, (name, rc, err[-500:])
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in err, err[-800:]
    assert not (world / "out_never").exists() and not (world / "tr_never" / "final").exists()


def test_every_verb_is_attacked():
    from contactflow.cli.main import VERBS

    attacked = {argv[0] for argv in _cases(__import__("pathlib").Path("/x")).values()}
    assert attacked == set(VERBS)


def test_imagine_accepts_the_flow_of_its_own_episode(world, tmp_path, capsys):
    rc = main(["imagine", "--model", "tiny", "--first-frame", str(world / "ds"), "--episode", "0", "--flow",
               str(world / "flows" / "ep_0.cflow.safetensors"), "--frames", "5", "--steps", "1", "--out",
               str(tmp_path / "im"), "--json"])
    assert rc == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "im" / "imagine.json").read_text())["frames"] == 5


def test_an_unexpected_error_is_a_short_message_and_debug_shows_the_traceback(monkeypatch, capsys):
    import contactflow.cli.info as info

    def boom(args):
        raise ZeroDivisionError("inner detail")

    monkeypatch.setattr(info, "run", boom)
    assert main(["info", "/x"]) == 1
    err = capsys.readouterr().err
    assert "internal error: ZeroDivisionError: inner detail" in err and "--debug" in err and "Traceback" not in err
    with pytest.raises(ZeroDivisionError):
        main(["info", "/x", "--debug"])


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EDQUOT])
def test_disk_full_and_read_only_are_one_line(monkeypatch, capsys, code):
    import contactflow.cli.info as info

    def full(args):
        raise OSError(code, os.strerror(code), "/data/out/file.parquet")

    monkeypatch.setattr(info, "run", full)
    assert main(["info", "/x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/data/out/file.parquet" in err[0]


def test_memory_error_is_one_line(monkeypatch, capsys):
    import contactflow.cli.info as info

    def huge(args):
        raise MemoryError

    monkeypatch.setattr(info, "run", huge)
    assert main(["info", "/x"]) == 2
    assert "out of memory" in capsys.readouterr().err


# ---------------------------------------------------------------- secrets
def test_redact_removes_url_credentials_and_key_values(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-verysecret123")
    text = "GET http://user:sk-verysecret123@host:8000/v1 failed; ray://admin:pw@head:10001; key sk-verysecret123"
    clean = redact(text)
    assert "sk-verysecret123" not in clean and "admin:pw" not in clean
    assert "http://***@host:8000/v1" in clean and "ray://***@head:10001" in clean
    assert one_line(RuntimeError("line1\nline2 http://u:p@h")) == "line1 line2 http://***@h"


def test_a_judge_base_url_key_never_appears_in_errors(monkeypatch):
    from contactflow.core.errors import ContactFlowError, ValidationError
    from contactflow.verify.judges import OpenAICompatibleJudge

    monkeypatch.setenv("MY_JUDGE_KEY", "topsecretvalue")
    video = np.zeros((4, 16, 16, 3), np.uint8)
    # a key inside the base URL is refused before any request, and the message does not repeat it
    with pytest.raises(ValidationError) as refused:
        OpenAICompatibleJudge("m", "http://user:topsecretvalue@127.0.0.1:9/v1", api_key_env="MY_JUDGE_KEY")
    assert "topsecretvalue" not in str(refused.value) and "credentials" in str(refused.value)
    judge = OpenAICompatibleJudge("m", "http://127.0.0.1:9/v1", api_key_env="MY_JUDGE_KEY", num_frames=2, timeout_s=2)
    with pytest.raises(ContactFlowError) as info:
        judge.judge(video, "put the cube in the tray", 8.0)
    assert "topsecretvalue" not in str(info.value) and "unreachable" in str(info.value)


@pytest.mark.parametrize("body,expected", [(b"<html>502 Bad Gateway</html>", "not JSON"),
                                           (b'{"error": "overloaded"}', "unexpected response"),
                                           (b'{"choices": [{"message": {"content": null}}]}', "not text")])
def test_judge_non_json_and_malformed_bodies_are_project_errors(monkeypatch, body, expected):
    import io
    import urllib.request

    from contactflow.core.errors import ContactFlowError
    from contactflow.verify.judges import OpenAICompatibleJudge

    class Resp(io.BytesIO):
        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

    monkeypatch.setattr(urllib.request, "urlopen", lambda req, timeout: Resp(body))
    monkeypatch.setenv("MY_JUDGE_KEY", "k3y-s3cr3t")
    judge = OpenAICompatibleJudge("m", "http://judge.local/v1", api_key_env="MY_JUDGE_KEY", num_frames=2)
    with pytest.raises(ContactFlowError, match=expected) as info:
        judge.judge(np.zeros((3, 8, 8, 3), np.uint8), "x", 8.0)
    assert "k3y-s3cr3t" not in str(info.value)


def test_judge_http_error_is_a_project_error(monkeypatch):
    import urllib.error
    import urllib.request

    from contactflow.core.errors import ContactFlowError
    from contactflow.verify.judges import OpenAICompatibleJudge

    def fail(req, timeout):
        raise urllib.error.HTTPError(req.full_url, 401, "Unauthorized", {}, None)

    monkeypatch.setattr(urllib.request, "urlopen", fail)
    monkeypatch.setenv("MY_JUDGE_KEY", "k3y-s3cr3t")
    judge = OpenAICompatibleJudge("m", "http://judge.local/v1", api_key_env="MY_JUDGE_KEY", num_frames=2)
    with pytest.raises(ContactFlowError, match="HTTP 401") as info:
        judge.judge(np.zeros((3, 8, 8, 3), np.uint8), "x", 8.0)
    assert "k3y-s3cr3t" not in str(info.value)


def test_gemini_judge_without_a_key_says_which_variable_to_set(monkeypatch):
    # the Gemini judge speaks the REST API over urllib (no google-genai): a missing key is one line
    from contactflow.core.errors import ContactFlowError
    from contactflow.verify.judges import GeminiJudge

    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    with pytest.raises(ContactFlowError, match=r"\$GEMINI_API_KEY"):
        GeminiJudge().judge(np.zeros((3, 8, 8, 3), np.uint8), "x", 8.0)


def test_ray_client_address_without_ray_client_is_one_line_and_secret_free(world, tmp_path, monkeypatch, capsys):
    import sys

    pytest.importorskip("ray")
    monkeypatch.setitem(sys.modules, "ray.util.client", None)
    rc = main(["extract", "--dataset", str(world / "ds"), "--out", str(tmp_path / "x"), "--no-progress",
               "--ray-address", "ray://admin:hunter2secret@head:10001"])
    err = capsys.readouterr().err
    assert rc == 2 and "ray[client]" in err and "hunter2secret" not in err
