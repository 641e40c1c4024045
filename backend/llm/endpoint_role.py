"""What every endpoint-backed provider shares (the captioner, background judge and merger in
backend/semantics/endpoint_providers.py, the relation judge in backend/edges/endpoint_judge.py):
failure counting, and the config of an LLM role that may share the VLM's endpoint."""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from backend.llm.client import ChatClient, ChatClientConfig, ChatEndpointError, OversizedAnswer

if TYPE_CHECKING:
    from backend.providers import BuildContext


class EndpointRole:
    """The shared part of every provider that answers through an endpoint client: its name and the
    answers it had to replace by a fallback, counted by kind (thread-safe)."""

    def __init__(self, client: ChatClient):
        if not isinstance(client, ChatClient):
            raise ValueError(f"an endpoint provider needs a backend.llm.ChatClient, got {type(client).__name__}")
        self.client = client
        self.name = client.name
        self.failures: Counter = Counter()
        """Answers replaced by the fallback, by kind: "endpoint error: <ChatEndpointError.kind>", "oversized answer",
        "empty answer", "unusable answer"."""
        self._failures_lock = threading.Lock()  # objects are described from several threads at once

    def _count_failure(self, kind: str) -> None:
        with self._failures_lock:
            self.failures[kind] += 1

    def _count_endpoint_failure(self, error: ChatEndpointError) -> str:
        """Count a ChatEndpointError by its kind and return the kind."""
        kind = "oversized answer" if isinstance(error, OversizedAnswer) else f"endpoint error: {error.kind}"
        self._count_failure(kind)
        return kind


@dataclass
class EndpointLlmConfig:
    """An LLM behind an OpenAI-compatible endpoint, for a role that reads text only."""

    share_vlm_endpoint: bool = True
    """Send these calls to the VLM's endpoint when the VLM is one (one endpoint answers everything,
    as GPT-4o does); False, or a VLM that is not an endpoint: to `endpoint`."""
    endpoint: ChatClientConfig = field(default_factory=ChatClientConfig)
    """This role's own endpoint (GPT-4o by default; vLLM or Ollama through base_url)."""

    def client(self, context: "BuildContext") -> ChatClient:
        shared = self.share_vlm_endpoint and context.vlm_endpoint is not None
        return context.chat_client(context.vlm_endpoint if shared else self.endpoint)
