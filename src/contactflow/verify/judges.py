"""Judges decide from an imagined rollout whether the task is solved.

Two VLM adapters (an OpenAI-compatible ``/chat/completions`` endpoint, Gemini's REST
``generateContent``) share one prompt (with the paper's "without unwanted consequences" rule) and
one answer parser; both speak HTTP through ``urllib`` and are tested against a loopback server
that speaks their API (never a real service). API keys come only from environment variables, are
sent in a header (never in the URL; a base URL carrying credentials is refused) and never
printed. The built-in ``ColorTrackJudge`` runs here: it is *not* a VLM, it tracks the target
object from its first-frame appearance and checks where it ends up.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from contactflow.core.errors import ContactFlowError, ValidationError, redact
from contactflow.core.validate import check_array
from contactflow.core.video import write_video
from contactflow.metrics.object_track import appearance_from_frame, track_object


@dataclass
class Verdict:
    """A judge's decision.

    Attributes:
        success: whether the rollout solves the task.
        confidence: in [0, 1] (vote share for VLM judges, a geometric score for built-ins).
        reason: short human-readable justification.
        finish_step: frame index at which the task is judged complete, or None.
        raw: the raw model answer(s), for auditing.
        masks: (T, H, W) bool, the object as the judge saw it in each frame (built-in judges).
    """

    success: bool
    confidence: float
    reason: str = ""
    finish_step: int | None = None
    raw: str | None = None
    masks: np.ndarray | None = None


@dataclass
class JudgeContext:
    """What a non-VLM judge needs besides the video.

    Attributes:
        object_mask: (H, W) bool mask of the target object in the first frame.
        target_mask: (H, W) bool mask of the target region (tray, marked area) in the image.
    """

    object_mask: np.ndarray | None = None
    target_mask: np.ndarray | None = None


@runtime_checkable
class Judge(Protocol):
    name: str

    def judge(self, video: np.ndarray, instruction: str, fps: float,
              context: JudgeContext | None = None) -> Verdict: ...


# ---------------------------------------------------------------------------- VLM prompt/parse
JUDGE_PROMPT = """You are a strict judge of robot manipulation videos.
Task instruction: "{instruction}"
You see {n} frames sampled uniformly from a {duration:.1f} s video, in temporal order.
Decide whether the task is fully accomplished by the last frame.
Rules: the task succeeds only if it is completed without unwanted consequences (for example
knocking over or dropping objects): the target is grasped and placed on the designated region
within the video. An object hovering above a container is NOT in or on it; if a condition
cannot be verified from the frames, answer failure; judge only what is visible.
Answer with JSON only: {{"success": 0 or 1, "finish_step": <index of the first frame where the
task is complete, or -1>, "reason": "<one sentence>"}}"""


def sample_frames(video: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` frames at ``linspace(0, T - 1, n)`` (all frames when T <= n) and their indices."""
    T = video.shape[0]
    idx = np.unique(np.linspace(0, T - 1, min(n, T)).round().astype(int))
    return video[idx], idx


def parse_verdict(text: str, frame_indices: np.ndarray | None = None) -> Verdict:
    """Parse a VLM answer: strips ``<think>`` blocks and code fences, reads the JSON object.

    Raises:
        ContactFlowError: when no JSON object with a ``success`` field is found.
    """
    cleaned = re.sub(r"<think>.*?</think>", "", text, flags=re.S)
    cleaned = re.sub(r"```(?:json)?", "", cleaned)
    match = re.search(r"\{.*\}", cleaned, flags=re.S)
    if not match:
        raise ContactFlowError(f"judge answer has no JSON object: {text[:200]!r}")
    try:
        obj = json.loads(match.group(0))
        success = bool(int(obj["success"]))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ContactFlowError(f"judge answer is not the expected JSON ({exc}): {text[:200]!r}") from exc
    step = obj.get("finish_step", -1)
    step = int(step) if isinstance(step, (int, float)) and step >= 0 else None
    if step is not None and frame_indices is not None and step < len(frame_indices):
        step = int(frame_indices[step])  # sampled-frame index -> video frame index
    return Verdict(success, 1.0, str(obj.get("reason", "")), step, text)


def _jpeg_data_url(frame: np.ndarray) -> str:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="JPEG", quality=90)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode()


def check_base_url(base_url: str, field: str = "base_url") -> str:
    """A judge endpoint's base URL: http(s), with no credentials in it (user:password@ or a key
    / token query parameter); keys travel in headers, from environment variables."""
    from urllib.parse import parse_qs, urlsplit

    u = urlsplit(str(base_url))
    if u.scheme not in ("http", "https") or not u.hostname:
        raise ValidationError(field, "an http(s) URL with a host", repr(_redact(base_url)))
    if u.username or u.password or any(k.lower() in ("key", "api_key", "apikey", "token", "access_token")
                                       for k in parse_qs(u.query)):
        raise ValidationError(field, "a URL without credentials (keys come from the environment, sent in a "
                                     "header)", "a URL with credentials in it")
    return str(base_url).rstrip("/")


def _redact(url: str) -> str:
    """``core.errors.redact`` plus ``key=`` / ``token=`` query values."""
    return redact(re.sub(r"(key|token)=[^&]*", r"\1=***", str(url)))


def http_json_transport(timeout_s: float) -> Callable[[str, dict, dict], dict]:
    """``f(url, headers, payload) -> response dict`` over urllib (errors name the URL, never a header)."""
    import urllib.error
    import urllib.request

    def post(url: str, headers: dict, payload: dict) -> dict:
        req = urllib.request.Request(url, data=json.dumps(payload).encode(), headers=headers, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=timeout_s) as resp:
                return json.loads(resp.read().decode())
        except urllib.error.HTTPError as exc:
            raise ContactFlowError(f"judge endpoint {_redact(url)} answered HTTP {exc.code}") from None
        except (urllib.error.URLError, TimeoutError, json.JSONDecodeError) as exc:
            raise ContactFlowError(f"judge endpoint {_redact(url)} unreachable or not JSON: "
                                   f"{type(exc).__name__}") from None

    return post


def _majority(verdicts: list[Verdict]) -> Verdict:
    yes = [v for v in verdicts if v.success]
    success = len(yes) * 2 > len(verdicts)
    chosen = yes if success else [v for v in verdicts if not v.success]
    steps = [v.finish_step for v in chosen if v.finish_step is not None]
    return Verdict(success, len(chosen) / len(verdicts), chosen[0].reason,
                   int(np.median(steps)) if steps else None, "\n---\n".join(v.raw or "" for v in verdicts))


class OpenAICompatibleJudge:
    """A VLM behind an OpenAI-compatible ``/chat/completions`` endpoint (vLLM, SGLang, OpenAI ...).

    Args:
        model: model name the server expects.
        base_url: e.g. ``http://localhost:8000/v1``.
        api_key_env: environment variable holding the key (may be unset for local servers).
        num_frames: frames sampled from the video (linspace).
        votes: answers sampled per video; the majority decides (WorldGym uses 5).
        transport: ``f(url, headers, payload) -> response dict``; defaults to urllib.
    """

    name = "openai-compatible-vlm"

    def __init__(self, model: str, base_url: str, api_key_env: str = "OPENAI_API_KEY", num_frames: int = 10,
                 votes: int = 1, temperature: float = 0.0, timeout_s: float = 120.0,
                 transport: Callable[[str, dict, dict], dict] | None = None):
        self.model, self.base_url, self.api_key_env = model, check_base_url(base_url), api_key_env
        self.num_frames, self.votes, self.temperature, self.timeout_s = num_frames, votes, temperature, timeout_s
        self.transport = transport or http_json_transport(timeout_s)

    def _ask(self, frames: np.ndarray, instruction: str, duration: float) -> str:
        content = [{"type": "text", "text": JUDGE_PROMPT.format(instruction=instruction, n=len(frames),
                                                                duration=duration)}]
        content += [{"type": "image_url", "image_url": {"url": _jpeg_data_url(f)}} for f in frames]
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(self.api_key_env)
        if key:
            headers["Authorization"] = f"Bearer {key}"
        payload = {"model": self.model, "temperature": self.temperature,
                   "messages": [{"role": "user", "content": content}]}
        resp = self.transport(f"{self.base_url}/chat/completions", headers, payload)
        try:
            content = resp["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise ContactFlowError(f"unexpected response from {redact(self.base_url)}: "
                                   f"{redact(str(resp)[:200])}") from None
        if not isinstance(content, str):
            raise ContactFlowError(f"unexpected response from {redact(self.base_url)}: the message content is "
                                   f"{type(content).__name__}, not text")
        return content

    def judge(self, video, instruction, fps, context=None) -> Verdict:
        video = check_array("video", video, (None, None, None, 3))
        frames, idx = sample_frames(video, self.num_frames)
        verdicts = []
        for _ in range(self.votes):
            text = self._ask(frames, instruction, len(video) / fps)
            try:
                verdicts.append(parse_verdict(text, idx))
            except ContactFlowError:  # re-prompt once on a malformed answer
                verdicts.append(parse_verdict(self._ask(frames, instruction, len(video) / fps), idx))
        return _majority(verdicts)


class GeminiJudge:
    """Gemini through its REST API (``POST {base_url}/v1beta/models/{model}:generateContent``):
    the whole clip as an inline mp4 at its real fps, JSON answer requested.

    Gemini samples video at 1 fps unless told otherwise, so ``videoMetadata.fps`` is set to the
    clip's rate (a 4 s clip would otherwise be judged from 4 frames). The key goes in the
    ``x-goog-api-key`` header, read from ``$api_key_env``.

    Args:
        model: e.g. ``"gemini-2.5-pro"``.
        base_url: the API root (default Google's).
        api_key_env: environment variable with the API key (required unless the server is local).
        votes: answers per video; the majority decides.
        transport: ``f(url, headers, payload) -> response dict``; defaults to urllib.
    """

    name = "gemini"

    def __init__(self, model: str = "gemini-2.5-pro", base_url: str = "https://generativelanguage.googleapis.com",
                 api_key_env: str = "GEMINI_API_KEY", votes: int = 1, temperature: float = 0.0,
                 timeout_s: float = 300.0, transport: Callable[[str, dict, dict], dict] | None = None):
        self.model, self.base_url, self.api_key_env = model, check_base_url(base_url), api_key_env
        self.votes, self.temperature = votes, temperature
        self.transport = transport or http_json_transport(timeout_s)

    def _ask(self, mp4: bytes, prompt: str, fps: float) -> str:
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(self.api_key_env)
        if key:
            headers["x-goog-api-key"] = key
        elif "googleapis.com" in self.base_url:
            raise ContactFlowError(f"the Gemini judge needs an API key in ${self.api_key_env}")
        payload = {"contents": [{"role": "user", "parts": [
            {"inlineData": {"mimeType": "video/mp4", "data": base64.b64encode(mp4).decode()},
             "videoMetadata": {"fps": float(fps)}},
            {"text": prompt}]}],
            "generationConfig": {"temperature": self.temperature, "responseMimeType": "application/json"}}
        resp = self.transport(f"{self.base_url}/v1beta/models/{self.model}:generateContent", headers, payload)
        try:
            return "".join(p.get("text", "") for p in resp["candidates"][0]["content"]["parts"])
        except (KeyError, IndexError, TypeError) as exc:
            raise ContactFlowError(f"unexpected response from {self.base_url}: {str(resp)[:200]}") from exc

    def judge(self, video, instruction, fps, context=None) -> Verdict:
        video = check_array("video", video, (None, None, None, 3))
        mp4 = _encode_mp4(video, fps)
        prompt = JUDGE_PROMPT.format(instruction=instruction, n=len(video), duration=len(video) / fps)
        verdicts = []
        for _ in range(self.votes):
            text = self._ask(mp4, prompt, fps)
            try:
                verdicts.append(parse_verdict(text))
            except ContactFlowError:  # re-prompt once on a malformed answer
                verdicts.append(parse_verdict(self._ask(mp4, prompt, fps)))
        return _majority(verdicts)


def _encode_mp4(video: np.ndarray, fps: float) -> bytes:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "clip.mp4")
        write_video(path, video, fps)
        with open(path, "rb") as f:
            return f.read()


# ---------------------------------------------------------------------------- built-in judge
@dataclass
class ColorTrackJudge:
    """Geometric built-in judge (not a VLM): track the target object, check where it ends.

    Tracking (``tracker``): ``"object_track"`` (default) is the validated evaluation tracker
    (``contactflow.metrics.object_track``: the object's first-frame appearance against the
    background, largest component, "not found" when too small); ``"color"`` is the older rule
    (pixels within ``color_tolerance`` of the median first-frame colour, largest blob);
    ``"auto"`` is ``object_track``. The rollout succeeds when, over the
    last ``final_frames`` frames, at least ``inside_fraction`` of the object's pixels lie inside
    ``context.target_mask`` and the object is visible (at least ``min_pixels``); a frame where
    the object is not found scores 0 (never replaced).

    Attributes:
        color_tolerance: RGB distance accepted as "the object's colour" (``"color"`` tracker).
        final_frames: frames at the end of the clip that are checked.
        inside_fraction: fraction of object pixels that must be inside the target region.
        min_pixels: fewer object pixels than this counts as "object not visible" (failure).
        tracker: ``"auto"``, ``"object_track"`` or ``"color"``.
    """

    color_tolerance: float = 40.0
    final_frames: int = 3
    inside_fraction: float = 0.6
    min_pixels: int = 4
    tracker: str = "auto"
    name: str = "color-track"

    def __post_init__(self):
        if self.tracker not in ("auto", "object_track", "color"):
            raise ValidationError("ColorTrackJudge.tracker", "'auto', 'object_track' or 'color'", repr(self.tracker))

    @property
    def tracker_used(self) -> str:
        return "object_track" if self.tracker == "auto" else self.tracker

    def locate(self, video: np.ndarray, object_mask: np.ndarray) -> list[np.ndarray]:
        """Per-frame (H, W) bool masks of the tracked object (empty where not found)."""
        if self.tracker_used == "object_track":
            track = track_object(video, appearance_from_frame(video[0], object_mask), min_pixels=self.min_pixels)
            return [np.asarray(m, bool) for m in track.mask]
        from scipy import ndimage

        ref = np.median(video[0][object_mask].reshape(-1, 3).astype(np.float32), axis=0)
        masks = []
        for frame in video:
            close = np.linalg.norm(frame.astype(np.float32) - ref, axis=-1) <= self.color_tolerance
            labels, n = ndimage.label(close)
            if n > 1:
                sizes = ndimage.sum(close, labels, index=np.arange(1, n + 1))
                close = labels == (1 + int(np.argmax(sizes)))
            masks.append(close)
        return masks

    def judge(self, video, instruction, fps, context=None) -> Verdict:
        video = check_array("video", video, (None, None, None, 3))
        if context is None or context.object_mask is None or context.target_mask is None:
            raise ValidationError("context", "JudgeContext with object_mask and target_mask", repr(context))
        om = check_array("context.object_mask", context.object_mask, video.shape[1:3]).astype(bool)
        tm = check_array("context.target_mask", context.target_mask, video.shape[1:3]).astype(bool)
        if not om.any():
            raise ValidationError("context.object_mask", "a non-empty mask", "an empty mask")
        masks = self.locate(video, om)
        fractions = []
        for m in masks[-self.final_frames:]:
            n = int(m.sum())
            fractions.append(float((m & tm).sum()) / n if n >= self.min_pixels else 0.0)
        score = float(np.mean(fractions))
        inside_per_frame = [(m & tm).sum() >= self.inside_fraction * max(m.sum(), 1) and m.sum() >= self.min_pixels
                            for m in masks]
        finish = next((t for t in range(len(masks)) if all(inside_per_frame[t:])), None)
        success = score >= self.inside_fraction
        return Verdict(success, score, f"{score:.0%} of the object inside the target region at the end "
                                       f"({self.tracker_used} tracker)", finish, None, np.stack(masks))
