"""The real semantics providers: a VLM / LLM behind an OpenAI-compatible endpoint (GPT-4o, vLLM
LLaVA, Ollama). The fourth role, the relation judge, is the edges stage's
(backend/edges/endpoint_judge.py) and works the same way.

The roles talk through one shared `backend.llm.ChatClient` (or one per endpoint, when the VLM
and the LLM are different servers: `BuildContext.chat_client`) and use the versioned prompt
files in backend/llm/prompts/. They look only at pixels and text (`ImageQuery.source`, where the pixels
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
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, Optional

from backend.llm.client import ChatClient, ChatClientConfig, ChatEndpointError
from backend.llm.endpoint_role import EndpointLlmConfig, EndpointRole
from backend.llm.json_answers import BackgroundReply, ConsensusReply, ask_json, parse_caption
from backend.llm.prompt_files import load_prompt
from backend.caption_checks import MAX_CAPTION_WORDS, context_problem
from backend.types import (
    INVALID_CAPTION,
    UNNAMED_CAPTION,
    BackgroundJudge,
    Captioner,
    CaptionMerger,
    ImageQuery,
)

if TYPE_CHECKING:
    from backend.providers import BuildContext


def quoted_context(context: str) -> str:
    """RAG context as the prompt shows it: each "; "-joined name in double quotes, comma-separated,
    keeping only names that pass the context rule (at most MAX_CAPTION_WORDS words of letters, digits,
    hyphens and apostrophes, so none can close its quotes); "nothing known" when none is left."""
    names = [" ".join(part.split()) for part in context.split(";")]
    kept = [name for name in names if name and context_problem(name, MAX_CAPTION_WORDS) is None]
    return ", ".join(f'"{name}"' for name in kept) if kept else "nothing known"


class EndpointCaptioner(EndpointRole, Captioner):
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


class EndpointBackgroundJudge(EndpointRole, BackgroundJudge):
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


class EndpointCaptionMerger(EndpointRole, CaptionMerger):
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


@dataclass
class EndpointProviders:
    """The three semantics roles on endpoints: one client for the VLM roles, one for merging (the
    relation judge is the edges stage's: backend/edges/endpoint_judge.py)."""

    captioner: EndpointCaptioner
    background: EndpointBackgroundJudge
    merger: EndpointCaptionMerger

    @staticmethod
    def build(vlm: ChatClient, llm: Optional[ChatClient] = None) -> "EndpointProviders":
        """`llm` defaults to `vlm`: one endpoint answers everything (GPT-4o)."""
        llm = llm or vlm
        return EndpointProviders(EndpointCaptioner(vlm), EndpointBackgroundJudge(vlm), EndpointCaptionMerger(llm))


@dataclass
class EndpointVlmConfig:
    """A VLM behind an OpenAI-compatible endpoint names crops, re-shots and composites and judges
    background (GPT-4o by default; LLaVA on vLLM or Ollama through base_url)."""

    kind: ClassVar[str] = "endpoint"

    endpoint: ChatClientConfig = field(default_factory=ChatClientConfig)
    """The endpoint; its API key is read from the environment variable api_key_env names."""

    def build(self, context: "BuildContext") -> tuple[EndpointCaptioner, EndpointBackgroundJudge]:
        client = context.chat_client(self.endpoint)
        return EndpointCaptioner(client), EndpointBackgroundJudge(client)


@dataclass
class EndpointMergerConfig(EndpointLlmConfig):
    """Caption merging by an LLM endpoint under the paper's rules (its consensus prompt)."""

    kind: ClassVar[str] = "endpoint"

    def build(self, context: "BuildContext") -> EndpointCaptionMerger:
        return EndpointCaptionMerger(self.client(context))
