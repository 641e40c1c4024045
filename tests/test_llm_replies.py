"""What an endpoint can send back that is not a usable chat completion, against a real local HTTP server.

Found by the fuzz benchmark (`python -m benchmarks.fuzz --target answer`, BENCHMARKS.md): a body
that is not JSON, JSON that is not a chat completion (a list, `choices` a string, `content` a
number), token counts that are not integers, an answer nested thousands of levels deep, or an
escaped lone surrogate in the answer made `ChatClient.chat`, `parse_answer` or the corrective
retry raise AttributeError, TypeError, JSONDecodeError, RecursionError or UnicodeEncodeError,
which the endpoint providers do not catch: one such answer ended the build.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from backend.llm import AnswerError, ChatClient, ChatClientConfig, ChatEndpointError, parse_answer
from backend.llm.json_answers import ConsensusReply, RelationReply
from backend.edges.endpoint_judge import EndpointRelationJudge
from backend.semantics.endpoint_providers import EndpointCaptioner
from backend.types import UNNAMED_CAPTION, ImageQuery, ObjectSummary


def completion(content, usage=None) -> dict:
    return {"id": "chatcmpl-test", "object": "chat.completion", "created": 0, "model": "test-model",
            "choices": [{"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": content}}],
            "usage": usage if usage is not None else {"prompt_tokens": 10, "completion_tokens": 3, "total_tokens": 13}}


class RawServer:
    """Answers each POST with the next (content type, body bytes) pushed, status 200."""

    def __init__(self) -> None:
        self.replies: deque[tuple[str, bytes]] = deque()
        self.bodies: list[dict] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            disable_nagle_algorithm = True

            def do_POST(self) -> None:
                server.bodies.append(json.loads(self.rfile.read(int(self.headers["Content-Length"]))))
                content_type, body = server.replies.popleft()
                self.send_response(200)
                self.send_header("Content-Type", content_type)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format, *args) -> None:
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True).start()

    def push(self, body, content_type: str = "application/json") -> None:
        self.replies.append((content_type, body if isinstance(body, bytes) else json.dumps(body).encode()))

    def client(self) -> ChatClient:
        base_url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        return ChatClient(ChatClientConfig(base_url=base_url, model="test-model", api_key_env=None, max_retries=0,
                                           cache_dir=None, timeout_s=5.0))


@pytest.fixture
def server():
    running = RawServer()
    yield running
    running.httpd.shutdown()
    running.httpd.server_close()


NOT_A_COMPLETION = [
    pytest.param(b'{"choices": [{"message": {"content": "a chair"', "application/json", id="cut-off JSON"),
    pytest.param(b'{"choices": [{"message": {"content": "a \xff chair"}}]}', "application/json", id="not UTF-8"),
    pytest.param(b"a chair", "text/plain", id="plain text"),
    pytest.param(b"[]", "application/json", id="a list"),
    pytest.param(b"null", "application/json", id="null"),
    pytest.param(b'{"choices": "a chair"}', "application/json", id="choices a string"),
    pytest.param(b'{"choices": {"0": {}}}', "application/json", id="choices an object"),
    pytest.param(b'{"choices": [null]}', "application/json", id="a null choice"),
    pytest.param(b'{"choices": [{"message": 5}]}', "application/json", id="message a number"),
    pytest.param(json.dumps(completion(5)).encode(), "application/json", id="content a number"),
    pytest.param(json.dumps(completion({"text": "a chair"})).encode(), "application/json", id="content an object"),
    pytest.param(b"[" * 5000 + b"]" * 5000, "application/json", id="nested 5000 deep"),
]


@pytest.mark.parametrize("body, content_type", NOT_A_COMPLETION)
def test_a_reply_that_is_not_a_chat_completion_is_an_endpoint_error(server, body, content_type):
    client = server.client()
    server.push(body, content_type)
    with pytest.raises(ChatEndpointError, match="not a chat completion"):
        client.chat("What is this?")
    # The provider falls back and counts it; the next answer is used again.
    captioner = EndpointCaptioner(client)
    image = ImageQuery(rgb=np.zeros((4, 4, 3), np.uint8))
    server.push(body, content_type)
    assert captioner.caption(image) == UNNAMED_CAPTION and captioner.failures == {"endpoint error: not a chat completion": 1}
    server.push(completion("a red chair"))
    assert captioner.caption(image) == "a red chair"


@pytest.mark.parametrize("usage", [{"prompt_tokens": "many"}, {"prompt_tokens": 1e999, "completion_tokens": [3]},
                                   {"prompt_tokens": -5, "completion_tokens": True}, "none"])
def test_token_counts_that_are_not_counts_are_counted_as_zero_and_the_answer_is_kept(server, usage):
    client = server.client()
    server.push(completion("a chair", usage=usage))
    reply = client.chat("What is this?")
    assert reply.text == "a chair" and reply.prompt_tokens == reply.completion_tokens == 0


def test_an_answer_nested_thousands_deep_is_an_answer_error():
    for opener, closer in (("[", "]"), ('{"a": ', "}")):
        text = '{"object_tag": ' + opener * 5000 + '"mug"' + closer * 5000 + "}"
        with pytest.raises(AnswerError):
            parse_answer(text, ConsensusReply)


def test_a_lone_surrogate_in_an_answer_does_not_stop_the_corrective_retry(server):
    judge = EndpointRelationJudge(server.client())
    server.push(completion('{"object_relation": "\ud800 on b"}'))  # json.dumps escapes it as \\ud800
    server.push(completion('{"object_relation": "a on b", "reason": "rests on it"}'))
    a = ObjectSummary(id=1, caption="cup", center=np.array([0.0, 0.0, 0.8]), extent=np.array([0.1, 0.1, 0.1]))
    b = ObjectSummary(id=2, caption="table", center=np.array([0.0, 0.0, 0.4]), extent=np.array([1.0, 1.0, 0.8]))
    assert judge.relate(a, b).relation == "a on b" and not judge.failures
    assert len(server.bodies) == 2  # the retry carried the first answer back, with the surrogate replaced
    assert "\ufffd on b" in json.dumps(server.bodies[1], ensure_ascii=False)


def test_relation_answers_are_still_read(server):
    """The strict reading keeps what worked: an ordinary answer, with usage, is unchanged."""
    client = server.client()
    server.push(completion('{"object_relation": "near", "reason": "close"}'))
    reply = client.chat("Relation?")
    assert parse_answer(reply.text, RelationReply).object_relation == "near"
    assert (reply.prompt_tokens, reply.completion_tokens) == (10, 3) and client.usage.prompt_tokens == 10
