"""The VLM judges speak their APIs over HTTP: a loopback server (127.0.0.1 only) that answers like
an OpenAI-compatible /chat/completions endpoint and like Gemini's REST generateContent."""

import base64
import json
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer

import numpy as np
import pytest

from contactflow.core.errors import ContactFlowError, ValidationError
from contactflow.verify.judges import JUDGE_PROMPT, GeminiJudge, OpenAICompatibleJudge

SECRET = "sk-test-0123456789abcdef"


def video(T=12):
    v = np.full((T, 32, 32, 3), 90, np.uint8)
    for t in range(T):
        v[t, 10:16, 2 + 2 * t:8 + 2 * t] = (220, 30, 30)
    return v


class Loopback:
    """Records each request (path, headers, JSON body) and answers with the queued replies."""

    def __init__(self, replies):
        self.requests, self.replies = [], list(replies)
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append((self.path, {k.lower(): v for k, v in self.headers.items()}, body))
                status, reply = outer.replies.pop(0)
                data = json.dumps(reply).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args):
                pass

        self.server = HTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()


def chat(text):
    return 200, {"choices": [{"message": {"role": "assistant", "content": text}}]}


def gemini(text):
    return 200, {"candidates": [{"content": {"role": "model", "parts": [{"text": text}]}}]}


def test_prompt_has_the_papers_unwanted_consequences_rule():
    assert "without unwanted consequences" in JUDGE_PROMPT and "knocking over or dropping" in JUDGE_PROMPT


def test_openai_compatible_judge_over_http(monkeypatch):
    monkeypatch.setenv("CF_TEST_KEY", SECRET)
    replies = [chat('{"success": 1, "finish_step": 3, "reason": "in the tray"}'), chat("no json here"),
               chat('{"success": 1, "finish_step": 4}'), chat('{"success": 0, "reason": "dropped"}')]
    with Loopback(replies) as srv:
        judge = OpenAICompatibleJudge("local-vl", srv.url + "/v1", api_key_env="CF_TEST_KEY", num_frames=10, votes=3)
        v = judge.judge(video(), "put the cube in the tray", 8.0)
    assert len(srv.requests) == 4  # 3 votes, one malformed answer re-prompted once
    path, headers, body = srv.requests[0]
    assert path == "/v1/chat/completions" and body["model"] == "local-vl"
    assert headers["authorization"] == f"Bearer {SECRET}" and SECRET not in path
    content = body["messages"][0]["content"]
    assert content[0]["type"] == "text" and "without unwanted consequences" in content[0]["text"]
    assert "put the cube in the tray" in content[0]["text"] and "10 frames" in content[0]["text"]
    images = [c for c in content if c["type"] == "image_url"]
    assert len(images) == 10 and images[0]["image_url"]["url"].startswith("data:image/jpeg;base64,")
    assert v.success and v.confidence == pytest.approx(2 / 3)


def test_gemini_judge_over_http_sends_the_clip_at_its_fps(monkeypatch):
    monkeypatch.setenv("CF_TEST_GEMINI", SECRET)
    with Loopback([gemini('```json\n{"success": 0, "finish_step": -1, "reason": "knocked over"}\n```')]) as srv:
        judge = GeminiJudge("gemini-test", srv.url, api_key_env="CF_TEST_GEMINI")
        v = judge.judge(video(), "put the cube in the tray", 8.0)
    path, headers, body = srv.requests[0]
    assert path == "/v1beta/models/gemini-test:generateContent"
    assert headers["x-goog-api-key"] == SECRET and "key=" not in path
    parts = body["contents"][0]["parts"]
    assert parts[0]["inlineData"]["mimeType"] == "video/mp4" and parts[0]["videoMetadata"]["fps"] == 8.0
    assert base64.b64decode(parts[0]["inlineData"]["data"])[4:8] == b"ftyp"  # an mp4
    assert "without unwanted consequences" in parts[1]["text"]
    assert body["generationConfig"]["responseMimeType"] == "application/json"
    assert not v.success and v.reason == "knocked over"


def test_http_errors_name_the_endpoint_never_the_key(monkeypatch):
    monkeypatch.setenv("CF_TEST_KEY", SECRET)
    with Loopback([(401, {"error": "bad key " + SECRET})]) as srv:
        judge = OpenAICompatibleJudge("m", srv.url + "/v1", api_key_env="CF_TEST_KEY")
        with pytest.raises(ContactFlowError) as err:
            judge.judge(video(), "x", 8.0)
    assert "401" in str(err.value) and SECRET not in str(err.value)


@pytest.mark.parametrize("url", ["http://user:pw@127.0.0.1:9/v1", "http://127.0.0.1:9/v1?key=abc",
                                 "https://x.example/v1?api_key=abc", "ftp://127.0.0.1/v1"])
def test_base_urls_with_credentials_are_refused(url):
    with pytest.raises(ValidationError) as err:
        OpenAICompatibleJudge("m", url)
    assert "abc" not in str(err.value) and "pw" not in str(err.value)
    with pytest.raises(ValidationError):
        GeminiJudge("m", url)


def test_gemini_needs_a_key_for_googles_endpoint(monkeypatch):
    monkeypatch.delenv("CF_NO_KEY", raising=False)
    with pytest.raises(ContactFlowError, match="CF_NO_KEY"):
        GeminiJudge("m", api_key_env="CF_NO_KEY", transport=lambda *a: {}).judge(video(), "x", 8.0)
