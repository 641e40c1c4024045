"""The relation judge behind an OpenAI-compatible endpoint: an LLM chooses among RELATIONS from
the two objects' tags and boxes, with the versioned few-shot prompt in backend/llm/prompts/.
A failed or unusable answer is "none" for that pair (no edge) and is counted, never the end of
the build."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from backend.llm.client import ChatEndpointError
from backend.llm.endpoint_role import EndpointLlmConfig, EndpointRole
from backend.llm.json_answers import RelationReply, ask_json
from backend.llm.prompt_files import load_prompt
from backend.types import ObjectSummary, RelationAnswer, RelationJudge

if TYPE_CHECKING:
    from backend.providers import BuildContext


def object_json(summary: ObjectSummary) -> dict:
    """What the relation prompt is told about an object: id, tag, box centre and size (cm precision)."""
    center = np.asarray(summary.center, dtype=float).reshape(-1)
    extent = np.asarray(summary.extent, dtype=float).reshape(-1)
    if center.shape != (3,) or extent.shape != (3,):
        raise ValueError(f"object {summary.id}: center and extent must be 3-vectors, got {center.shape} and {extent.shape}")
    return {"id": int(summary.id), "object_tag": summary.caption,
            "bbox_center": [round(float(v), 2) for v in center], "bbox_extent": [round(float(v), 2) for v in extent]}


class EndpointRelationJudge(EndpointRole, RelationJudge):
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
class EndpointJudgeConfig(EndpointLlmConfig):
    """The relation judge: an LLM endpoint with the paper's few-shot edge prompt."""

    kind: ClassVar[str] = "endpoint"

    def build(self, context: "BuildContext") -> EndpointRelationJudge:
        return EndpointRelationJudge(self.client(context))
