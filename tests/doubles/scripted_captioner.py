"""Test double for a Captioner: answers by the kind of image it is shown, from a script.

Crops are answered in turn from `crop_answers` (the i-th crop query gets the i-th answer, cycling),
re-shots with `reshot_answer`, composites with `composite_answer`. It records every query and
context. It reads no pixels and knows nothing about the object: it stands in for a provider whose
answers a test needs to fix, such as one that abstains.
"""

from __future__ import annotations

from backend.types import Captioner, ImageQuery


class ScriptedCaptioner(Captioner):
    name = "scripted (test double)"

    def __init__(self, crop_answers: list[str], reshot_answer: str = "unknown", composite_answer: str = "unknown"):
        self.crop_answers = list(crop_answers)
        self.reshot_answer = reshot_answer
        self.composite_answer = composite_answer
        self.queries: list[tuple[str, str | None]] = []
        self._crop_calls = 0

    def caption(self, image: ImageQuery, context: str | None = None) -> str:
        self.queries.append((image.kind, context))
        if image.kind == "reshot":
            return self.reshot_answer
        if image.kind == "composite":
            return self.composite_answer
        answer = self.crop_answers[self._crop_calls % len(self.crop_answers)]
        self._crop_calls += 1
        return answer
