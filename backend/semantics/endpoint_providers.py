"""The real providers: a VLM / LLM behind an OpenAI-compatible endpoint (GPT-4o, vLLM LLaVA, Ollama).

All four roles talk through one shared `backend.llm.ChatClient` (or one per role, when the
VLM and the LLM are different servers) and use the versioned prompt files in
backend/llm/prompts/. They look only at pixels and text (`ImageQuery.source`, where the pixels
came from, is not sent).

A request that fails degrades that one answer and never the build. When the endpoint fails
(`ChatEndpointError`: refused, unreachable or out of retries: "endpoint error: HTTP 500", "endpoint
error: timeout", "endpoint error: not a chat completion", ...), answers more
than the client's size limits (`OversizedAnswer`, never parsed: "oversized answer"), answers
empty (no choices, no text: "empty answer"), or gives an answer that cannot be used even after
one corrective retry ("unusable answer"), the provider falls back and counts the failure by kind
in `failures` (metrics.json `provider_failures`):
- captioner: UNNAMED_CAPTION, an abstention (the object is never named by a failure);
- background judge: False (keep the object; pruning a real object loses it for good);
- caption merger: INVALID_CAPTION (no rule could be applied);
- relation judge: "none", with the failure as the reason.

Captions (crop, re-shot, RAG re-caption and the merger's tag) must pass the node-caption rule of
`backend.caption_checks`, else they are unusable answers. RAG context reaches the
prompt only as double-quoted names that pass the context rule there (which forbids quotes);
anything else in a context string is left out of the prompt.
"""

from __future__ import annotations

import json
import threading
from collections import Counter
from dataclasses import dataclass
from typing import Optional

import numpy as np

from backend.llm.client import ChatClient, ChatEndpointError, OversizedAnswer
from backend.llm.json_answers import BackgroundReply, ConsensusReply, RelationReply, ask_json, parse_caption
from backend.llm.prompt_files import load_prompt
from backend.caption_checks import MAX_CAPTION_WORDS, context_problem
from backend.types import (
    INVALID_CAPTION,
    UNNAMED_CAPTION,
    BackgroundJudge,
    Captioner,
    CaptionMerger,
    ImageQuery,
    ObjectSummary,
    RelationAnswer,
    RelationJudge,
)


class _EndpointProvider:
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


def quoted_context(context: str) -> str:
    """RAG context as the prompt shows it: each "; "-joined name in double quotes, comma-separated,
    keeping only names that pass the context rule (at most MAX_CAPTION_WORDS words of letters, digits,
    hyphens and apostrophes, so none can close its quotes); "nothing known" when none is left."""
    names = [" ".join(part.split()) for part in context.split(";")]
    kept = [name for name in names if name and context_problem(name, MAX_CAPTION_WORDS) is None]
    return ", ".join(f'"{name}"' for name in kept) if kept else "nothing known"


class EndpointCaptioner(_EndpointProvider, Captioner):
    """VLM captions: the caption prompt, or with `context` the RAG re-caption prompt."""

    def caption(self, image: ImageQuery, context: Optional[str] = None) -> str:
        if context is None:
            prompt = load_prompt("caption").render()
            role = "caption"
        else:
            template = load_prompt("rag_recaption")
            description = template.fragment(image.kind)
            prompt = template.render(image_description=description, context=quoted_context(context))
            role = "rag_recaption"
        try:
            reply = self.client.chat(prompt, images=[image.rgb], role=role)
        except ChatEndpointError as exc:
            self._count_endpoint_failure(exc)
            return UNNAMED_CAPTION
        if not reply.text.strip():
            self._count_failure("empty answer")
            return UNNAMED_CAPTION
        caption = parse_caption(reply.text)
        if caption == INVALID_CAPTION:
            self._count_failure("unusable answer")
            return UNNAMED_CAPTION
        return caption


class EndpointBackgroundJudge(_EndpointProvider, BackgroundJudge):
    """VLM background check of the best crop (wall, floor, ceiling, other structure)."""

    def is_background(self, image: ImageQuery, caption: str) -> bool:
        try:
            answer = ask_json(self.client, load_prompt("background"), BackgroundReply,
                              fields={"caption": caption}, images=[image.rgb], role="background")
        except ChatEndpointError as exc:
            self._count_endpoint_failure(exc)
            return False
        if answer.value is None:
            self._count_failure("unusable answer")
            return False
        return answer.value.is_background


class EndpointCaptionMerger(_EndpointProvider, CaptionMerger):
    """LLM consensus caption under the paper's rules (part-whole, size, modifiers, synonyms, else invalid)."""

    def merge(self, captions: list[str], reshot_caption: str) -> str:
        query = json.dumps({"reshot_caption": reshot_caption, "image_captions": list(captions)}, ensure_ascii=False)
        try:
            answer = ask_json(self.client, load_prompt("consensus"), ConsensusReply,
                              fields={"captions_json": query}, role="consensus")
        except ChatEndpointError as exc:
            self._count_endpoint_failure(exc)
            return INVALID_CAPTION
        if answer.value is None:
            self._count_failure("unusable answer")
            return INVALID_CAPTION
        return answer.value.object_tag


def object_json(summary: ObjectSummary) -> dict:
    """What the relation prompt is told about an object: id, tag, box centre and size (cm precision)."""
    center = np.asarray(summary.center, dtype=float).reshape(-1)
    extent = np.asarray(summary.extent, dtype=float).reshape(-1)
    if center.shape != (3,) or extent.shape != (3,):
        raise ValueError(f"object {summary.id}: center and extent must be 3-vectors, got {center.shape} and {extent.shape}")
    return {"id": int(summary.id), "object_tag": summary.caption,
            "bbox_center": [round(float(v), 2) for v in center], "bbox_extent": [round(float(v), 2) for v in extent]}


class EndpointRelationJudge(_EndpointProvider, RelationJudge):
    """LLM relation among RELATIONS from the two objects' tags and boxes ("a" is the first object)."""

    def relate(self, a: ObjectSummary, b: ObjectSummary) -> RelationAnswer:
        query = json.dumps({"object1": object_json(a), "object2": object_json(b)}, ensure_ascii=False)
        try:
            answer = ask_json(self.client, load_prompt("relation"), RelationReply,
                              fields={"objects_json": query}, role="relation")
        except ChatEndpointError as exc:
            kind = self._count_endpoint_failure(exc)
            return RelationAnswer(relation="none", reason=f"{kind}: {exc}")
        if answer.value is None:
            self._count_failure("unusable answer")
            return RelationAnswer(relation="none", reason=f"unusable LLM answer: {answer.error}")
        return RelationAnswer(relation=answer.value.object_relation, reason=answer.value.reason)


@dataclass
class EndpointProviders:
    """The four real providers, built on one client for the VLM roles and one for the LLM roles."""

    captioner: EndpointCaptioner
    background: EndpointBackgroundJudge
    merger: EndpointCaptionMerger
    relation: EndpointRelationJudge

    @staticmethod
    def build(vlm: ChatClient, llm: Optional[ChatClient] = None) -> "EndpointProviders":
        """`llm` defaults to `vlm`: one endpoint answers everything (GPT-4o)."""
        llm = llm or vlm
        return EndpointProviders(EndpointCaptioner(vlm), EndpointBackgroundJudge(vlm),
                                 EndpointCaptionMerger(llm), EndpointRelationJudge(llm))
