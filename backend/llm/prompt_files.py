"""The versioned prompt files in backend/llm/prompts/ and their rendering into chat turns.

A prompt file is plain text:

    # comment lines (why the prompt says what it says)
    version: 3
    === system
    the system message
    === example user
    a few-shot input            (any number of example user / example assistant pairs, in order)
    === example assistant
    its answer
    === user
    the question, with $fields filled by render()
    === fragment NAME
    a piece of text the code picks by name (a retry message, a description of the image)

Fields use `string.Template` syntax ($name) so that JSON braces in the text need no escaping.
The version is part of the response cache key: change it whenever the wording changes.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from string import Template

PROMPT_NAMES = ("caption", "background", "consensus", "rag_recaption", "relation")
"""The prompt files the endpoint providers use (backend/llm/prompts/NAME.txt)."""

_SECTION = re.compile(r"^=== (system|user|example user|example assistant|fragment [A-Za-z0-9_]+)\s*$")
_VERSION = re.compile(r"^version:\s*(\S+)\s*$")


@dataclass(frozen=True)
class RenderedPrompt:
    """A prompt with its fields filled: the turns of one chat request, before images are attached."""

    name: str
    """Prompt file name ("caption", ...) or "inline" for a prompt given as a string."""
    version: str
    """The prompt file's version ("" for inline prompts); part of the cache key."""
    system: str
    """System message text ("" for none)."""
    user: str
    """The question; the request's images are attached to this turn."""
    examples: tuple[tuple[str, str], ...] = ()
    """Few-shot (user, assistant) pairs sent before the question."""
    followups: tuple[tuple[str, str], ...] = ()
    """(role, text) turns after the question: a rejected answer and the request to correct it."""

    def followed_by(self, assistant_text: str, user_text: str) -> "RenderedPrompt":
        """This prompt plus the model's previous answer and a corrective user turn."""
        turns = self.followups + (("assistant", assistant_text), ("user", user_text))
        return RenderedPrompt(self.name, self.version, self.system, self.user, self.examples, turns)

    @staticmethod
    def inline(user: str, system: str = "") -> "RenderedPrompt":
        """A one-off prompt that comes from no file (version "")."""
        return RenderedPrompt(name="inline", version="", system=system, user=user)


@dataclass(frozen=True)
class PromptTemplate:
    """One parsed prompt file."""

    name: str
    version: str
    system: str
    user: str
    examples: tuple[tuple[str, str], ...] = ()
    fragments: dict[str, str] = field(default_factory=dict)

    def render(self, **fields: str) -> RenderedPrompt:
        """Fill the $fields of the system and user text; a missing field raises ValueError."""
        return RenderedPrompt(
            name=self.name,
            version=self.version,
            system=_substitute(self.name, "system", self.system, fields),
            user=_substitute(self.name, "user", self.user, fields),
            examples=self.examples,
        )

    def fragment(self, fragment_name: str, **fields: str) -> str:
        """The named fragment with its $fields filled."""
        if fragment_name not in self.fragments:
            raise ValueError(
                f"prompt {self.name!r} has no fragment {fragment_name!r} (it has {sorted(self.fragments)})"
            )
        return _substitute(self.name, f"fragment {fragment_name}", self.fragments[fragment_name], fields)


def _substitute(prompt: str, section: str, text: str, fields: dict[str, str]) -> str:
    try:
        return Template(text).substitute(fields)
    except KeyError as exc:
        raise ValueError(f"prompt {prompt!r} ({section}) needs the field ${exc.args[0]}, got {sorted(fields)}") from None
    except ValueError as exc:
        raise ValueError(f"prompt {prompt!r} ({section}) has a malformed $field: {exc}") from None


def parse_prompt(name: str, text: str) -> PromptTemplate:
    """Parse the text of a prompt file (see the module docs); malformed files raise ValueError."""
    version = None
    sections: list[tuple[str, list[str]]] = []
    for line_number, line in enumerate(text.splitlines(), start=1):
        header = _SECTION.match(line)
        if header:
            sections.append((header.group(1), []))
        elif sections:
            sections[-1][1].append(line)
        elif line.startswith("#") or not line.strip():
            continue
        elif _VERSION.match(line):
            version = _VERSION.match(line).group(1)
        else:
            raise ValueError(f"prompt {name!r} line {line_number}: expected a comment, the version or a section, got {line!r}")
    if version is None:
        raise ValueError(f"prompt {name!r} has no 'version: ...' line")
    system, user = "", None
    examples: list[tuple[str, str]] = []
    pending_example: str | None = None
    fragments: dict[str, str] = {}
    for kind, lines in sections:
        body = "\n".join(lines).strip()
        if kind == "system":
            system = body
        elif kind == "user":
            user = body
        elif kind == "example user":
            if pending_example is not None:
                raise ValueError(f"prompt {name!r}: an example user turn has no example assistant answer")
            pending_example = body
        elif kind == "example assistant":
            if pending_example is None:
                raise ValueError(f"prompt {name!r}: an example assistant answer has no example user turn before it")
            examples.append((pending_example, body))
            pending_example = None
        else:
            fragments[kind.removeprefix("fragment ")] = body
    if pending_example is not None:
        raise ValueError(f"prompt {name!r}: the last example user turn has no example assistant answer")
    if not user:
        raise ValueError(f"prompt {name!r} has no '=== user' section")
    return PromptTemplate(name=name, version=version, system=system, user=user, examples=tuple(examples), fragments=fragments)


@lru_cache(maxsize=None)
def load_prompt(name: str) -> PromptTemplate:
    """The prompt file backend/llm/prompts/NAME.txt, parsed (cached per name)."""
    if name not in PROMPT_NAMES:
        raise ValueError(f"unknown prompt {name!r}; the prompt files are {PROMPT_NAMES}")
    text = resources.files("backend.llm.prompts").joinpath(f"{name}.txt").read_text(encoding="utf-8")
    return parse_prompt(name, text)


def prompt_versions() -> dict[str, str]:
    """Every prompt file's version, for a run's provenance."""
    return {name: load_prompt(name).version for name in PROMPT_NAMES}
