"""Test double: a small real HTTP server that speaks OpenAI's POST /v1/chat/completions.

It stands in for GPT-4o / vLLM / Ollama in tests. It listens on 127.0.0.1 (port 0, so the OS
picks a free port) in a background thread, records every request (headers, JSON body, the
images decoded from their data URLs) and the most requests it served at once, and answers
either from a script of `Scripted` replies (first in, first out) or from a responder function.
It has no model: what it answers is what the test told it to.
"""

from __future__ import annotations

import base64
import gzip
import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable, Optional

import cv2
import numpy as np


@dataclass
class Scripted:
    """One reply of the fake server."""

    content: Optional[str] = "a chair"
    """choices[0].message.content of a 200 reply."""
    status: int = 200
    """HTTP status; anything but 200 sends an OpenAI-style error body."""
    headers: dict[str, str] = field(default_factory=dict)
    """Extra response headers (Retry-After, ...)."""
    delay_s: float = 0.0
    """Seconds to wait before answering."""
    prompt_tokens: int = 10
    completion_tokens: int = 3
    error_message: str = "scripted error"
    """The error body's message for a non-200 status."""
    chunked: bool = False
    """Send the body with Transfer-Encoding: chunked (64 KiB chunks) and no Content-Length."""
    content_encoding: Optional[str] = None
    """"gzip": send the body gzip-compressed with that Content-Encoding, whatever the client asked for."""
    raw_body: Optional[bytes] = None
    """Send exactly these bytes as the 200 body (garbage instead of a chat completion)."""
    no_choices: bool = False
    """A 200 chat completion whose `choices` list is empty."""


@dataclass
class SeenRequest:
    """One request the server received."""

    path: str
    headers: dict[str, str]
    """Header names in lower case."""
    body: dict[str, Any]
    received_at: float

    @property
    def messages(self) -> list[dict[str, Any]]:
        return self.body.get("messages", [])

    def texts(self) -> list[str]:
        """The text of every message, in order (text parts joined for content-part messages)."""
        out = []
        for message in self.messages:
            content = message["content"]
            if isinstance(content, str):
                out.append(content)
            else:
                out.append("\n".join(p["text"] for p in content if p.get("type") == "text"))
        return out

    def images(self) -> list[np.ndarray]:
        """Every image_url part decoded from its data URL to RGB uint8."""
        images = []
        for message in self.messages:
            content = message["content"]
            if isinstance(content, str):
                continue
            for part in content:
                if part.get("type") != "image_url":
                    continue
                url = part["image_url"]["url"]
                header, payload = url.split(",", 1)
                assert header == "data:image/png;base64", header
                buffer = np.frombuffer(base64.b64decode(payload), dtype=np.uint8)
                bgr = cv2.imdecode(buffer, cv2.IMREAD_COLOR)
                images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        return images


class FakeOpenAIServer:
    """Use as a context manager; `base_url` is http://127.0.0.1:PORT/v1."""

    def __init__(self, responder: Optional[Callable[[SeenRequest], Scripted]] = None):
        self.responder = responder or (lambda request: Scripted())
        self.script: deque[Scripted] = deque()
        self.requests: list[SeenRequest] = []
        self.max_active = 0
        self._active = 0
        self._lock = threading.Lock()
        self._server: Optional[ThreadingHTTPServer] = None
        self._thread: Optional[threading.Thread] = None

    @property
    def base_url(self) -> str:
        assert self._server is not None, "server not started"
        return f"http://127.0.0.1:{self._server.server_address[1]}/v1"

    def push(self, *replies: Scripted) -> None:
        """Queue replies to send before falling back to the responder."""
        with self._lock:
            self.script.extend(replies)

    def __enter__(self) -> "FakeOpenAIServer":
        self._server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler_class())
        self._server.daemon_threads = True
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.02}, name="fake-openai", daemon=True
        )
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        assert self._server is not None and self._thread is not None
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5)

    def _reply_for(self, request: SeenRequest) -> Scripted:
        with self._lock:
            self.requests.append(request)
            self._active += 1
            self.max_active = max(self.max_active, self._active)
            scripted = self.script.popleft() if self.script else None
        return scripted if scripted is not None else self.responder(request)

    def _done(self) -> None:
        with self._lock:
            self._active -= 1

    def _handler_class(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def handle(self) -> None:
                try:
                    super().handle()
                except (BrokenPipeError, ConnectionResetError):  # the client hung up (a size limit stopped its read)
                    pass

            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", "0"))
                body = json.loads(self.rfile.read(length) or b"{}")
                request = SeenRequest(self.path, {k.lower(): v for k, v in self.headers.items()}, body, time.monotonic())
                try:
                    reply = server._reply_for(request)
                    if reply.delay_s:
                        time.sleep(reply.delay_s)
                    if self.path != "/v1/chat/completions":
                        reply = Scripted(status=404, error_message=f"no route {self.path}")
                    payload = self._payload(reply, body)
                    if reply.content_encoding == "gzip":
                        payload = gzip.compress(payload)
                    self.send_response(reply.status)
                    self.send_header("Content-Type", "application/json")
                    if reply.chunked:
                        self.send_header("Transfer-Encoding", "chunked")
                    else:
                        self.send_header("Content-Length", str(len(payload)))
                    if reply.content_encoding:
                        self.send_header("Content-Encoding", reply.content_encoding)
                    for name, value in reply.headers.items():
                        self.send_header(name, value)
                    self.end_headers()
                    if reply.chunked:
                        for start in range(0, len(payload), 65536):
                            piece = payload[start : start + 65536]
                            self.wfile.write(b"%x\r\n%s\r\n" % (len(piece), piece))
                        self.wfile.write(b"0\r\n\r\n")
                    else:
                        self.wfile.write(payload)
                finally:
                    server._done()

            @staticmethod
            def _payload(reply: Scripted, body: dict[str, Any]) -> bytes:
                if reply.status != 200:
                    error = {"message": reply.error_message, "type": "scripted", "code": str(reply.status)}
                    return json.dumps({"error": error}).encode()
                if reply.raw_body is not None:
                    return reply.raw_body
                return json.dumps({
                    "id": "chatcmpl-fake",
                    "object": "chat.completion",
                    "created": 0,
                    "model": body.get("model", ""),
                    "choices": [] if reply.no_choices else [{"index": 0, "finish_reason": "stop",
                                 "message": {"role": "assistant", "content": reply.content}}],
                    "usage": {"prompt_tokens": reply.prompt_tokens, "completion_tokens": reply.completion_tokens,
                              "total_tokens": reply.prompt_tokens + reply.completion_tokens},
                }).encode()

            def log_message(self, format: str, *args: Any) -> None:
                pass

        return Handler
