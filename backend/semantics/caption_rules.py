"""The deterministic caption merger: the paper's object-document rules, applied with the lexicon.

`RuleCaptionMerger` ("rules") turns the consensus crop captions and the re-shot caption into one
caption, as the paper's LLM prompt does, without a model. Captions that are INVALID_CAPTION or
name nothing (abstentions such as "object" or "unknown", `lexicon.is_abstention`) are dropped first; the re-shot caption counts as one
caption among the others. With every caption parsed by `backend.semantics.lexicon`:

1. Part-whole: the answer is a name W among the captions such that every caption names W, a
   name broader than W, or a part of W / contents that fill it ("books", "a book" and
   "a bookcase" -> bookcase: the crops saw what covered the bookcase). When several names
   qualify, the most specific one; when unrelated names qualify, the rule does not apply.
   The rule fires when at least one caption names a part or contents.
2. Size: captions naming W that differ only by size words ("small mug", "large mug") name one
   thing; the size words they disagree on are dropped.
3. Modifier removal: other modifiers the captions naming W disagree on (colours, materials,
   states, any word before the head) are dropped; those they all share are kept, provided the
   result still names W ("white mug" + "white ceramic mug" -> "white mug").
4. Synonyms: captions with different names for W, or broader names of it, give W's canonical
   name, the most specific common one ("couch" + "sofa" -> "sofa", "table" + "desk" -> "desk").
5. Majority: when no W covers every caption, the captions are grouped by each candidate W
   (the captions that W's rule 1 would accept). The largest group wins when it is the only
   group of its size, holds at least two captions and more than half of them, and leaves at
   most `max_outliers` (default 1) captions out; the group is then merged by rules 1-4.
6. Otherwise INVALID_CAPTION ("no match").

The result is always written with canonical names (shared modifiers first), so "couch" comes
back as "sofa". `merge_with_reason` reports every rule that fired, in the order above.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Optional

from backend.semantics.lexicon import Lexicon, NounPhrase, default_lexicon
from backend.types import INVALID_CAPTION, CaptionMerger
from shared.errors import ConfigError

RULE_SINGLE = "single"
RULE_AGREE = "agree"
RULE_PART_WHOLE = "part-whole"
RULE_SIZE = "size"
RULE_MODIFIERS = "modifiers"
RULE_SYNONYMS = "synonyms"
RULE_MAJORITY = "majority"
RULE_NO_MATCH = "no match"
RULE_NO_CAPTIONS = "no captions"


@dataclass
class RuleMergerConfig:
    """The deterministic caption merger."""

    kind: ClassVar[str] = "rules"

    max_outliers: int = 1
    """Most captions the majority rule may overrule (see the module docs); 0 turns the rule off."""
    keep_shared_modifiers: bool = True
    """Keep the modifiers every caption of the answer shares ("white mug"); False answers the bare name."""

    def __post_init__(self) -> None:
        if self.max_outliers < 0:
            raise ConfigError(f"max_outliers must be >= 0, got {self.max_outliers}")

    def build(self, context: "BuildContext") -> "RuleCaptionMerger":
        return RuleCaptionMerger(self)


@dataclass(frozen=True)
class MergeDecision:
    """One merged caption and how it was reached, for review."""

    caption: str
    """The merged caption, or INVALID_CAPTION."""
    rules: tuple[str, ...]
    """Every rule that fired, in the module's order (e.g. ("majority", "synonyms"))."""
    reason: str
    """One sentence saying why, naming the captions involved."""

    @property
    def rule(self) -> str:
        """The rules joined with "+" ("majority+synonyms"): one label for a review panel."""
        return "+".join(self.rules)


@dataclass
class _Resolution:
    name: str
    modifiers: tuple[str, ...]
    rules: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


class RuleCaptionMerger(CaptionMerger):
    """The offline CaptionMerger: the paper's merging rules on the lexicon, no model involved."""

    name = "rules"

    def __init__(self, config: Optional[RuleMergerConfig] = None, lexicon: Optional[Lexicon] = None):
        self.config = config or RuleMergerConfig()
        self.lexicon = lexicon or default_lexicon()

    def merge(self, captions: list[str], reshot_caption: str) -> str:
        return self.merge_with_reason(captions, reshot_caption).caption

    def merge_with_rule(self, captions: list[str], reshot_caption: str) -> tuple[str, str]:
        decision = self.merge_with_reason(captions, reshot_caption)
        return decision.caption, decision.rule

    def merge_with_reason(self, captions: list[str], reshot_caption: Optional[str]) -> MergeDecision:
        if isinstance(captions, str):
            raise ValueError(f"captions must be a list of strings, got the string {captions!r}")
        texts = list(captions) + ([] if reshot_caption is None else [reshot_caption])
        phrases = [self.lexicon.parse(t) for t in texts if t != INVALID_CAPTION and not self.lexicon.is_abstention(t)]
        phrases = [p for p in phrases if p.canonical]
        if not phrases:
            return MergeDecision(INVALID_CAPTION, (RULE_NO_CAPTIONS,), f"no usable caption among {texts!r}")
        resolution = self._resolve(phrases)
        if resolution is not None:
            rules = resolution.rules or [RULE_SINGLE if len(phrases) == 1 else RULE_AGREE]
            return MergeDecision(self._write(resolution), tuple(rules), self._reason(phrases, resolution))
        majority = self._majority(phrases)
        if majority is not None:
            group, resolution = majority
            outliers = [p.text for p in phrases if p not in group]
            note = f"{len(group)} of {len(phrases)} captions agree on {resolution.name}; overruled: {', '.join(outliers)}"
            rules = [RULE_MAJORITY, *resolution.rules]
            return MergeDecision(self._write(resolution), tuple(rules), "; ".join([note, *resolution.notes]))
        names = ", ".join(dict.fromkeys(p.canonical for p in phrases))
        return MergeDecision(INVALID_CAPTION, (RULE_NO_MATCH,), f"no rule reconciles the captions: {names}")

    # Rules 1-4 ------------------------------------------------------------------------

    def _accepts(self, name: str, whole: str) -> bool:
        """Rule 1's test: `name` names `whole`, something broader, or a part/contents of it."""
        return self.lexicon.covers(name, whole) or self.lexicon.occludes_whole(name, whole)

    def _answer_name(self, phrases: list[NounPhrase]) -> Optional[str]:
        names = list(dict.fromkeys(p.canonical for p in phrases))
        qualifying = [w for w in names if all(self._accepts(n, w) for n in names)]
        most_specific = [w for w in qualifying if not any(o != w and self.lexicon.covers(w, o) for o in qualifying)]
        return most_specific[0] if len(most_specific) == 1 else None

    def _resolve(self, phrases: list[NounPhrase]) -> Optional[_Resolution]:
        whole = self._answer_name(phrases)
        if whole is None:
            return None
        direct = [p for p in phrases if self.lexicon.covers(p.canonical, whole)]
        parts = [p for p in phrases if p not in direct]
        shared = [m for m in direct[0].modifiers if all(m in p.modifiers for p in direct)] if direct else []
        disagreeing = {m for p in direct for m in p.modifiers} - set(shared)
        resolution = _Resolution(whole, tuple(dict.fromkeys(shared)))
        if parts:
            resolution.rules.append(RULE_PART_WHOLE)
            part_names = ", ".join(dict.fromkeys(p.canonical for p in parts))
            resolution.notes.append(f"{part_names} is part or contents of {whole} (likely occlusion)")
        sizes = sorted(m for m in disagreeing if self.lexicon.modifier_kind(m) == "size")
        others = sorted(m for m in disagreeing if self.lexicon.modifier_kind(m) != "size")
        if sizes:
            resolution.rules.append(RULE_SIZE)
            resolution.notes.append(f"size words differ ({', '.join(sizes)}): the same {whole}")
        if others:
            resolution.rules.append(RULE_MODIFIERS)
            resolution.notes.append(f"modifiers dropped: {', '.join(others)}")
        if len({p.canonical for p in direct}) > 1 or len({p.head for p in direct}) > 1:
            resolution.rules.append(RULE_SYNONYMS)
            heads = ", ".join(dict.fromkeys(p.head for p in direct))
            resolution.notes.append(f"{heads} name the same thing; most specific: {whole}")
        return resolution

    # Rule 5 ---------------------------------------------------------------------------

    def _majority(self, phrases: list[NounPhrase]) -> Optional[tuple[list[NounPhrase], _Resolution]]:
        if self.config.max_outliers == 0:
            return None
        groups: dict[frozenset[int], None] = {}
        for whole in dict.fromkeys(p.canonical for p in phrases):
            members = frozenset(i for i, p in enumerate(phrases) if self._accepts(p.canonical, whole))
            groups[members] = None
        sizes = sorted((len(g) for g in groups), reverse=True)
        best = max(groups, key=len)
        n = len(phrases)
        unique = len(sizes) == 1 or sizes[1] < sizes[0]
        if not unique or len(best) < 2 or 2 * len(best) <= n or n - len(best) > self.config.max_outliers:
            return None
        group = [phrases[i] for i in sorted(best)]
        resolution = self._resolve(group)
        return None if resolution is None else (group, resolution)

    # Output ---------------------------------------------------------------------------

    def _write(self, resolution: _Resolution) -> str:
        if self.config.keep_shared_modifiers and resolution.modifiers:
            with_modifiers = " ".join([*resolution.modifiers, resolution.name])
            if self.lexicon.canonical(with_modifiers) == resolution.name:
                return with_modifiers
        return resolution.name

    def _reason(self, phrases: list[NounPhrase], resolution: _Resolution) -> str:
        if resolution.notes:
            return "; ".join(resolution.notes)
        if len(phrases) == 1:
            return f"one usable caption: {phrases[0].text}"
        return f"all {len(phrases)} captions name {resolution.name}"
