"""Caption vocabulary: normalisation, head noun phrases, synonyms, broader names, parts of wholes.

The data lives in `lexicon.yaml` beside this module; this module only reads it. A caption is
handled in four steps:

1. `normalize`: lower case, punctuation dropped (hyphens inside words kept), lead-ins such as
   "a photo of" removed from the start, articles and quantifiers ("a", "the", "some", ...)
   removed everywhere. "A photo of some white books." -> "white books".
2. `parse` finds the head noun phrase: the phrase ends at the first phrase break ("with", "on",
   "and", a comma, ...) that has a word before it and does not begin a known name ("standing"
   in "a standing lamp" is none); "X of Y" keeps Y when X is a collective
   ("a stack of books" -> books) and X otherwise ("the handle of the fridge" -> handle), unless
   the lexicon knows the whole "X of Y" ("piece of fruit"). The head is then the longest run of
   final words the lexicon knows, tried as written and with the last word made singular
   ("white office chairs" -> "office chair"); the words before it are the modifiers. When no
   final words are known, leading modifier words (colours, materials, sizes, states: the lists
   in the YAML) are removed, the last word is made singular, and what remains is the head.
   A modifier is never removed from the end: "orange" alone is the fruit, "orange mug" a mug.
3. `canonical` maps the head to its concept's name: "couch" -> sofa, "tv" -> television.
   A name that several concepts share is a broader concept of its own, not one of them:
   "table" (desk, coffee table, side table, dining table), "chair" (also a category itself;
   office chair and armchair are chairs), "cabinet", "lamp", "screen", "seat", "pot", "dish",
   "board", "fruit", "notebook". `generic_of` gives a name's broader names. Unknown heads are
   their own canonical name.
4. Relations: `is_part_of(part, whole)` from the part-whole table (a part listed for a whole also
   belongs to the names broader and narrower than that whole: a leg listed for "chair" is part
   of an office chair, a drawer listed for a desk is part of "a table"); `occludes_whole` adds
   contents that hide their container ("books" for a bookcase), which caption merging treats
   like parts (the paper's part-whole rule) and the edge stage must not (books are "in" it).
   `can_be_part` is False for a known name that is no part of anything (a chair, a cup).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Optional

import yaml

from backend.types import INVALID_CAPTION

LEXICON_PATH = Path(__file__).with_name("lexicon.yaml")
"""The vocabulary file shipped with the package."""

_TOKEN = re.compile(r"[a-z0-9]+(?:[-'][a-z0-9]+)*|[,;]")


def tokenize(text: str) -> list[str]:
    """Lower-case word tokens; hyphenated and apostrophe words stay whole; commas and semicolons are tokens."""
    if not isinstance(text, str):
        raise ValueError(f"a caption must be a string, got {type(text).__name__}: {text!r}")
    return _TOKEN.findall(text.lower().replace("_", " "))


@dataclass(frozen=True)
class Concept:
    """One thing the lexicon knows, under its canonical name."""

    name: str
    """Canonical name (for the synthetic world's categories: the category)."""
    synonyms: tuple[str, ...] = ()
    """Other names for exactly this thing."""
    is_a: tuple[str, ...] = ()
    """Direct broader names (concepts themselves)."""


@dataclass(frozen=True)
class NounPhrase:
    """A parsed caption."""

    text: str
    """The normalised caption (see `Lexicon.normalize`)."""
    head: str
    """The words naming the thing, as written (singular), e.g. "swivel chair"."""
    modifiers: tuple[str, ...]
    """The words of the noun phrase before the head, in order, e.g. ("black", "leather")."""
    canonical: str
    """The concept's canonical name, or the head itself when the lexicon does not know it."""
    known: bool
    """Whether the head is a name in the lexicon."""


class Lexicon:
    """The vocabulary of `lexicon.yaml` (or another file of the same shape) and its queries."""

    def __init__(self, data: dict):
        try:
            self.version = int(data["version"])
            self._lead_ins = sorted((tuple(tokenize(s)) for s in data["lead_ins"]), key=len, reverse=True)
            self._articles = frozenset(data["articles"])
            self._modifier_kind = {w: kind for kind, words in data["modifiers"].items() for w in words}
            self._collectives = frozenset(data["collectives"])
            self._breaks = frozenset(data["phrase_breaks"])
            self._irregular = dict(data["irregular_plurals"])
            self._not_plural = frozenset(data["not_plural"])
            concepts = [
                Concept(c["name"], tuple(c.get("synonyms") or ()), tuple(c.get("is_a") or ())) for c in data["concepts"]
            ]
            parts_table, contents_table = data["parts"], data["contents"]
            abstentions = data["abstentions"]
            self._abstain_names = frozenset(" ".join(tokenize(n)) for n in abstentions["names"])
            self._abstain_phrases = tuple(" ".join(tokenize(p)) for p in abstentions["phrases"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"lexicon data is missing or misshapes a section: {exc!r}") from exc
        self.concepts: dict[str, Concept] = {}
        self._by_name: dict[str, str] = {}
        for concept in concepts:
            if concept.name in self.concepts:
                raise ValueError(f"concept {concept.name!r} is listed twice")
            self.concepts[concept.name] = concept
            for name in (concept.name, *concept.synonyms):
                key = " ".join(tokenize(name))
                if key in self._by_name and self._by_name[key] != concept.name:
                    raise ValueError(f"name {name!r} belongs to both {self._by_name[key]!r} and {concept.name!r}")
                self._by_name[key] = concept.name
        for concept in concepts:
            unknown = [p for p in concept.is_a if p not in self.concepts]
            if unknown:
                raise ValueError(f"concept {concept.name!r} is_a unknown concepts {unknown}")
        self._longest_name = max(len(name.split()) for name in self._by_name)
        self._ancestors = {name: self._walk_up(name) for name in self.concepts}
        self._parts = self._relation_table(parts_table, "parts")
        self._contents = self._relation_table(contents_table, "contents")

    def is_abstention(self, caption: Optional[str]) -> bool:
        """True when an answer names nothing: None, empty after normalisation, one of the YAML's
        abstention names ("object", "unknown", ...) or holding one of its phrases ("cannot tell")."""
        if caption is None or not isinstance(caption, str):
            return True
        text = self.normalize(caption)
        if not text or text in self._abstain_names:
            return True
        spaced = f" {' '.join(tokenize(caption))} "
        return any(f" {phrase} " in spaced for phrase in self._abstain_phrases)

    @classmethod
    def from_yaml(cls, path: Path | str = LEXICON_PATH) -> Lexicon:
        with open(path, encoding="utf-8") as stream:
            return cls(yaml.safe_load(stream))

    def _walk_up(self, name: str) -> tuple[str, ...]:
        """Broader names of `name`, nearest first (breadth first); ValueError on a cycle."""
        order: list[str] = []
        frontier = list(self.concepts[name].is_a)
        while frontier:
            nxt: list[str] = []
            for parent in frontier:
                if parent == name:
                    raise ValueError(f"concept {name!r} is broader than itself (an is_a cycle)")
                if parent not in order:
                    order.append(parent)
                    nxt.extend(self.concepts[parent].is_a)
            frontier = nxt
        return tuple(order)

    def _relation_table(self, table: dict, section: str) -> dict[str, tuple[str, ...]]:
        out: dict[str, tuple[str, ...]] = {}
        for part, wholes in table.items():
            names = [part, *wholes]
            unknown = [n for n in names if n not in self.concepts]
            if unknown:
                raise ValueError(f"{section}: {unknown} are not concepts of the lexicon")
            out[part] = tuple(wholes)
        return out

    # Words ----------------------------------------------------------------------------

    def modifier_kind(self, word: str) -> Optional[str]:
        """"colour", "material", "size" or "state" for a modifier word, else None."""
        return self._modifier_kind.get(word)

    def singular(self, word: str) -> str:
        """The singular of a common English plural; other words unchanged."""
        if word in self._irregular:
            return self._irregular[word]
        if word in self._not_plural or len(word) <= 2 or not word.endswith("s"):
            return word
        if word.endswith("ies") and len(word) > 4:
            return word[:-3] + "y"
        if word.endswith(("ches", "shes", "xes", "sses", "zes")):
            return word[:-2]
        if word.endswith(("ss", "us", "is")):
            return word
        return word[:-1]

    # Captions -------------------------------------------------------------------------

    def _normal_tokens(self, caption: str) -> list[str]:
        tokens = tokenize(caption)
        stripped = True
        while stripped and tokens:
            stripped = False
            for lead in self._lead_ins:
                if tuple(tokens[: len(lead)]) == lead:
                    tokens = tokens[len(lead) :]
                    stripped = True
                    break
            while tokens and tokens[0] in self._articles:
                tokens = tokens[1:]
                stripped = True
        return [t for t in tokens if t not in self._articles]

    def normalize(self, caption: str) -> str:
        """Lower case, no punctuation, lead-ins and articles removed (see the module docs)."""
        return " ".join(t for t in self._normal_tokens(caption) if t not in (",", ";"))

    def _longest_known_suffix(self, tokens: list[str]) -> Optional[tuple[int, str, str]]:
        """(start, head as written, concept) of the longest final run of words the lexicon knows."""
        if not tokens:
            return None
        singular = tokens[:-1] + [self.singular(tokens[-1])]
        for start in range(len(tokens)):
            for variant in (tokens, singular):
                head = " ".join(variant[start:])
                if head in self._by_name:
                    return start, head, self._by_name[head]
        return None

    def _name_starts_at(self, tokens: list[str], start: int) -> bool:
        """Whether a known name of two or more words starts at `start` ("standing lamp": "standing" is no break there)."""
        for end in range(start + 2, min(len(tokens), start + self._longest_name) + 1):
            words = tokens[start:end]
            if " ".join(words) in self._by_name or " ".join(words[:-1] + [self.singular(words[-1])]) in self._by_name:
                return True
        return False

    def parse(self, caption: str) -> NounPhrase:
        """The head noun phrase of a caption (see the module docs). Empty captions parse to empty heads."""
        tokens = self._normal_tokens(caption)
        text = " ".join(t for t in tokens if t not in (",", ";"))
        cut = next((i for i, t in enumerate(tokens) if i > 0 and t in self._breaks and not self._name_starts_at(tokens, i)),
                   len(tokens))  # fmt: skip
        tokens = tokens[:cut]
        if "of" in tokens[1:]:
            at = tokens.index("of", 1)
            whole = self._longest_known_suffix(tokens)
            if whole is None or whole[0] > at:  # the lexicon does not know the "X of Y" as one name
                if tokens[at - 1] in self._collectives:
                    tokens = tokens[at + 1 :]
                else:
                    tokens = tokens[:at]
        tokens = [t for t in tokens if t not in (",", ";")]
        while tokens and tokens[0] == "of":
            tokens = tokens[1:]
        match = self._longest_known_suffix(tokens)
        if match is not None:
            start, head, concept = match
            return NounPhrase(text, head, tuple(tokens[:start]), concept, True)
        start = 0
        while start < len(tokens) - 1 and self.modifier_kind(tokens[start]) is not None:
            start += 1
        words = tokens[start:]
        if words:
            words = words[:-1] + [self.singular(words[-1])]
        head = " ".join(words)
        return NounPhrase(text, head, tuple(tokens[:start]), head, False)

    def canonical(self, caption: str) -> str:
        """The canonical name of what the caption names ("a black leather couch." -> "sofa")."""
        return self.parse(caption).canonical

    def is_known(self, name: str) -> bool:
        return self.parse(name).known

    def same_object(self, a: str, b: str) -> bool:
        """True when the two captions are equal after normalisation or are synonyms (same canonical name)."""
        pa, pb = self.parse(a), self.parse(b)
        return pa.canonical != "" and (pa.text == pb.text or pa.canonical == pb.canonical)

    # The concept graph ----------------------------------------------------------------

    def generic_of(self, name: str) -> tuple[str, ...]:
        """The broader names of what `name` names, nearest first ("office chair" -> chair, seat, furniture)."""
        return self._ancestors.get(self.canonical(name), ())

    def _is_broader_or_equal(self, broad: str, narrow: str) -> bool:
        """Canonical names: `broad` is `narrow` or one of its broader names."""
        return broad == narrow or broad in self._ancestors.get(narrow, ())

    def covers(self, broad: str, narrow: str) -> bool:
        """True when caption `broad` names what `narrow` names, or something broader ("table", "desk")."""
        cb, cn = self.canonical(broad), self.canonical(narrow)
        return cb != "" and self._is_broader_or_equal(cb, cn)

    def compatible(self, a: str, b: str) -> bool:
        """True when one caption's name is the other's or broader than it ("table" and "desk")."""
        ca, cb = self.canonical(a), self.canonical(b)
        return ca != "" and (self._is_broader_or_equal(ca, cb) or self._is_broader_or_equal(cb, ca))

    def most_specific(self, names: Iterable[str]) -> Optional[str]:
        """The canonical name that every name is, or is broader than; None when they branch or are unrelated.

        ["couch", "sofa"] -> "sofa"; ["table", "desk"] -> "desk"; ["office chair", "armchair"] -> None.
        """
        canon = list(dict.fromkeys(self.canonical(n) for n in names))
        if not canon or "" in canon:
            return None
        for candidate in canon:
            if all(self._is_broader_or_equal(other, candidate) for other in canon):
                return candidate
        return None

    def names_category(self, caption: str, category: str) -> bool:
        """Does the caption correctly name an object of `category`: the category, a synonym, or a broader name?

        "table" names a desk; "desk" does not name a dining table; "chair" names an office chair.
        """
        return self._is_broader_or_equal(self.canonical(caption), self.canonical(category)) and self.canonical(caption) != ""

    def _listed_for(self, table: dict[str, tuple[str, ...]], item: str, whole: str) -> bool:
        w = self.canonical(whole)
        listed = table.get(self.canonical(item), ())
        return any(self._is_broader_or_equal(entry, w) or self._is_broader_or_equal(w, entry) for entry in listed)

    def is_part_of(self, part: str, whole: str) -> bool:
        """True when `part` names a part of what `whole` names ("fridge handle", "refrigerator")."""
        return self._listed_for(self._parts, part, whole)

    def can_be_part(self, caption: str) -> bool:
        """False only for a known name that the part-whole table never lists as a part, nor a name
        broader or narrower than one: a chair or a cup is a whole thing. Unknown names and
        abstentions are True (nothing says they cannot be)."""
        phrase = self.parse(caption)
        if not phrase.known:
            return True
        name = phrase.canonical
        return any(self._is_broader_or_equal(part, name) or self._is_broader_or_equal(name, part) for part in self._parts)

    def occludes_whole(self, name: str, whole: str) -> bool:
        """A part of `whole`, or contents that fill it and can hide it from view ("books", "bookcase")."""
        return self._listed_for(self._parts, name, whole) or self._listed_for(self._contents, name, whole)

    def whole_of(self, part: str, candidates: Iterable[str], include_contents: bool = False) -> Optional[str]:
        """The canonical name of the first candidate that `part` is a part of (or fills, with include_contents)."""
        test = self.occludes_whole if include_contents else self.is_part_of
        for candidate in candidates:
            if self.canonical(candidate) != self.canonical(part) and test(part, candidate):
                return self.canonical(candidate)
        return None


@lru_cache(maxsize=1)
def default_lexicon() -> Lexicon:
    """The lexicon shipped in `lexicon.yaml`, loaded once."""
    return Lexicon.from_yaml(LEXICON_PATH)


def normalize(caption: str) -> str:
    return default_lexicon().normalize(caption)


def is_abstention(caption: Optional[str]) -> bool:
    return default_lexicon().is_abstention(caption)


def names_something(caption: Optional[str]) -> bool:
    """True for a caption that can stand for an object: neither an abstention nor INVALID_CAPTION."""
    return caption is not None and caption != INVALID_CAPTION and not is_abstention(caption)


def parse(caption: str) -> NounPhrase:
    return default_lexicon().parse(caption)


def canonical(caption: str) -> str:
    return default_lexicon().canonical(caption)


def same_object(a: str, b: str) -> bool:
    return default_lexicon().same_object(a, b)


def generic_of(name: str) -> tuple[str, ...]:
    return default_lexicon().generic_of(name)


def names_category(caption: str, category: str) -> bool:
    return default_lexicon().names_category(caption, category)


def is_part_of(part: str, whole: str) -> bool:
    return default_lexicon().is_part_of(part, whole)


def whole_of(part: str, candidates: Iterable[str], include_contents: bool = False) -> Optional[str]:
    return default_lexicon().whole_of(part, candidates, include_contents)


def can_be_part(caption: str) -> bool:
    return default_lexicon().can_be_part(caption)
