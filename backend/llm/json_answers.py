"""Model answers that should be JSON (or a short noun phrase), parsed, repaired and validated.

Models wrap JSON in ```json fences, put a sentence before it, use single quotes or leave a
trailing comma. `extract_json_object` undoes those; `parse_answer` then fills a dataclass and
runs its checks. `ask_json` asks, and when the answer is still unusable asks once more with a
corrective turn (the prompt file's json_retry fragment) before it gives up with a failure value
(`JsonAnswer.value is None`, `error` says why) rather than an exception that would end the run.
"""

from __future__ import annotations

import ast
import json
import logging
import re
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, Optional, Sequence, TypeVar

import dacite
import numpy as np

from backend.llm.prompt_files import PromptTemplate
from backend.caption_checks import MAX_CAPTION_WORDS, caption_problem
from backend.types import INVALID_CAPTION, RELATIONS

if TYPE_CHECKING:
    from backend.llm.client import ChatClient

log = logging.getLogger(__name__)

T = TypeVar("T")

_FENCE = re.compile(r"```(?:json|JSON)?\s*(.*?)```", re.DOTALL)
_TRAILING_COMMA = re.compile(r",\s*([}\]])")
_JSON_LITERALS = {"true": "True", "false": "False", "null": "None"}


class AnswerError(ValueError):
    """An answer that is not the JSON object its prompt asked for; the message says what is wrong."""


def extract_json_object(text: str) -> dict[str, Any]:
    """The JSON object in a model's answer, repaired where that is safe; AnswerError when there is none."""
    candidates = [m.group(1) for m in _FENCE.finditer(text)] + [text]
    for candidate in candidates:
        start, end = candidate.find("{"), candidate.rfind("}")
        if start < 0 or end <= start:
            continue
        body = candidate[start : end + 1]
        for attempt in (body, _TRAILING_COMMA.sub(r"\1", body)):
            try:
                value = json.loads(attempt)
            except (json.JSONDecodeError, RecursionError):  # RecursionError: nested thousands of levels deep
                continue
            if isinstance(value, dict):
                return value
        value = _python_literal(_TRAILING_COMMA.sub(r"\1", body))
        if isinstance(value, dict):
            return value
    raise AnswerError(f"no JSON object found in the answer {_clip(text)!r}")


def _python_literal(body: str) -> Any:
    """Single-quoted pseudo-JSON read as a Python literal (true/false/null mapped), or None."""
    pythonic = re.sub(r"\b(true|false|null)\b", lambda m: _JSON_LITERALS[m.group(1)], body)
    try:
        return ast.literal_eval(pythonic)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return None


def parse_answer(text: str, schema: type[T]) -> T:
    """The answer as an instance of the dataclass `schema` (extra keys ignored); AnswerError if it does not fit."""
    data = extract_json_object(text)
    try:
        return dacite.from_dict(schema, data, config=dacite.Config(strict=False))
    except dacite.DaciteError as exc:
        raise AnswerError(f"the JSON does not fit {schema.__name__}: {exc}") from None
    except ValueError as exc:
        raise AnswerError(f"{schema.__name__}: {exc}") from None


@dataclass
class JsonAnswer(Generic[T]):
    """The outcome of `ask_json`: a value, or None and the reason."""

    value: Optional[T]
    """The validated answer, or None when every attempt failed."""
    raw: list[str] = field(default_factory=list)
    """The model's text for each attempt, in order."""
    error: Optional[str] = None
    """Why the last attempt was rejected (None on success)."""

    @property
    def ok(self) -> bool:
        return self.value is not None


def ask_json(
    client: "ChatClient",
    template: PromptTemplate,
    schema: type[T],
    fields: dict[str, str],
    images: Sequence[np.ndarray] = (),
    role: Optional[str] = None,
    corrective_retries: int = 1,
) -> JsonAnswer[T]:
    """Ask `template` (filled with `fields`) and validate the answer as `schema`.

    An unusable answer is sent back with the template's json_retry fragment up to
    `corrective_retries` times. Endpoint failures (ChatEndpointError) are not caught here.
    """
    if corrective_retries < 0:
        raise ValueError(f"corrective_retries must be >= 0, got {corrective_retries}")
    prompt = template.render(**fields)
    answer: JsonAnswer[T] = JsonAnswer(value=None)
    for attempt in range(corrective_retries + 1):
        reply = client.chat(prompt, images=images, role=role or template.name)
        answer.raw.append(reply.text)
        try:
            answer.value = parse_answer(reply.text, schema)
            answer.error = None
            return answer
        except AnswerError as exc:
            answer.error = str(exc)
        if attempt < corrective_retries:
            prompt = prompt.followed_by(reply.text, template.fragment("json_retry", problem=answer.error))
    log.warning("%s: unusable answer after %d attempts: %s", template.name, len(answer.raw), answer.error)
    return answer


def _clip(text: str, limit: int = 200) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _tag(text: str) -> str:
    """A caption or tag normalised: lower case, single spaces, no surrounding quotes or end punctuation."""
    return " ".join(text.strip().strip("\"'`").rstrip(".!;:,").split()).lower()


@dataclass
class ConsensusReply:
    """The consensus prompt's answer (backend/llm/prompts/consensus.txt)."""

    object_tag: str
    """The merged name, or "invalid"."""
    reason: str = ""
    """Which rule applied."""
    possible_tags: list[str] = field(default_factory=list)
    """The candidates the model considered."""

    def __post_init__(self) -> None:
        self.object_tag = _tag(self.object_tag)
        if not self.object_tag:
            raise ValueError("object_tag is empty")
        if self.object_tag in ("none", "unknown", INVALID_CAPTION):
            self.object_tag = INVALID_CAPTION
        problem = caption_problem(self.object_tag)
        if problem is not None:  # it becomes a node's caption: the same rule as every caption
            raise ValueError(f"object_tag is not a short noun phrase: {problem}")


@dataclass
class BackgroundReply:
    """The background prompt's answer (backend/llm/prompts/background.txt)."""

    answer: str
    """"yes" (building structure) or "no"."""
    category: Optional[str] = None
    """wall, floor, ceiling or other, when the answer is yes."""

    def __post_init__(self) -> None:
        self.answer = _tag(self.answer)
        if self.answer not in ("yes", "no"):
            raise ValueError(f"answer must be \"yes\" or \"no\", got {self.answer!r}")
        self.category = _tag(self.category) if self.category else None

    @property
    def is_background(self) -> bool:
        return self.answer == "yes"


_RELATION_SYNONYMS = {"none of these": "none", "none of the above": "none", "no relation": "none"}


@dataclass
class RelationReply:
    """The relation prompt's answer (backend/llm/prompts/relation.txt)."""

    object_relation: str
    """One of backend.types.RELATIONS."""
    reason: str = ""
    """A short explanation."""

    def __post_init__(self) -> None:
        relation = _tag(self.object_relation)
        relation = _RELATION_SYNONYMS.get(relation, relation)
        if relation not in RELATIONS:
            raise ValueError(f"object_relation must be one of {list(RELATIONS)}, got {self.object_relation!r}")
        self.object_relation = relation


_CAPTION_LEAD = re.compile(r"^(?:the\s+)?(?:central\s+|main\s+)?(?:object|item|thing)\s+(?:in the (?:image|picture)\s+)?is\s+", re.I)


def parse_caption(text: str, max_words: int = MAX_CAPTION_WORDS) -> str:
    """A VLM's caption as a short noun phrase ("The object is a red chair." -> "a red chair").

    Only the first line is kept; an empty answer gives INVALID_CAPTION. Longer answers are cut
    to `max_words` words so that one talkative reply cannot dominate the text embeddings. An
    answer that then fails the node-caption rule (`backend.caption_checks`: a word
    that is not one, such as brackets, code or control characters, or over MAX_WORD_CHARS
    characters) is INVALID_CAPTION: a caption is a noun phrase, not whatever text came back.
    """
    lines = [line for line in text.strip().splitlines() if line.strip()]
    if not lines:
        return INVALID_CAPTION
    caption = _CAPTION_LEAD.sub("", lines[0].strip().strip("\"'`*"))
    words = _tag(caption).split()[:max_words]
    if not words:
        return INVALID_CAPTION
    caption = " ".join(words)
    return caption if caption_problem(caption) is None else INVALID_CAPTION
