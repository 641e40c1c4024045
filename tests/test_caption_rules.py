"""The lexicon (normalisation, synonyms, broader names, parts) and the deterministic caption merger."""

from __future__ import annotations

import itertools

import pytest
import yaml

from backend.perception.yolox import COCO_CLASSES
from backend.semantics.caption_rules import (
    RULE_AGREE,
    RULE_MAJORITY,
    RULE_MODIFIERS,
    RULE_NO_CAPTIONS,
    RULE_NO_MATCH,
    RULE_PART_WHOLE,
    RULE_SINGLE,
    RULE_SIZE,
    RULE_SYNONYMS,
    RuleCaptionMerger,
    RuleMergerConfig,
)
from backend.semantics.lexicon import LEXICON_PATH, Lexicon, default_lexicon
from backend.types import INVALID_CAPTION, CaptionMerger
from shared.sim.catalog import CATEGORIES, STRUCTURAL

LEX = default_lexicon()
MERGER = RuleCaptionMerger()


# Lexicon --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "caption, text, head, modifiers, canonical",
    [
        ("A photo of some white books.", "white books", "books", ("white",), "books"),
        ("It is a black leather couch next to a wall", "black leather couch next to wall", "couch", ("black", "leather"), "sofa"),
        ("Two light-grey Office Chairs", "light-grey office chairs", "office chair", ("light-grey",), "office chair"),
        ("the handle of the fridge", "handle of fridge", "handle", (), "handle"),
        ("a stack of books", "stack of books", "stack of books", (), "books"),
        ("a large pile of red books", "large pile of red books", "books", ("red",), "books"),
        ("an orange", "orange", "orange", (), "orange"),
        ("an orange mug", "orange mug", "mug", ("orange",), "mug"),
        ("a large white board", "large white board", "white board", ("large",), "whiteboard"),
        ("a bookcase and some books.", "bookcase and books", "bookcase", (), "bookcase"),
        ("a standing lamp", "standing lamp", "standing lamp", (), "floor lamp"),
        ("small blue widgets", "small blue widgets", "widget", ("small", "blue"), "widget"),
        ("", "", "", (), ""),
    ],
)
def test_parse(caption, text, head, modifiers, canonical):
    phrase = LEX.parse(caption)
    assert (phrase.text, phrase.head, phrase.modifiers, phrase.canonical) == (text, head, modifiers, canonical)
    assert phrase.known == (canonical not in ("widget", ""))


@pytest.mark.parametrize("word, singular", [("chairs", "chair"), ("shelves", "shelf"), ("boxes", "box"),
                                             ("batteries", "battery"), ("glasses", "glass"), ("glass", "glass"),
                                             ("scissors", "scissors"), ("bus", "bus"), ("vases", "vase")])
def test_singular(word, singular):
    assert LEX.singular(word) == singular


def test_every_concept_name_and_synonym_parses_to_its_concept():
    for concept in LEX.concepts.values():
        for name in (concept.name, *concept.synonyms):
            assert LEX.canonical(name) == concept.name, name


def test_every_synthetic_category_and_synonym_names_its_category():
    for category in [*CATEGORIES.values(), *STRUCTURAL.values()]:
        assert LEX.canonical(category.name) == category.name
        for synonym in category.synonyms:
            assert LEX.names_category(synonym, category.name), (synonym, category.name)
            assert LEX.names_category(f"A dark wooden {synonym}.", category.name), synonym
            assert LEX.names_category(f"a photo of two small {synonym}s.", category.name) or synonym.endswith("s")


def test_a_name_shared_by_unrelated_categories_is_a_broader_name_not_one_of_them():
    users: dict[str, list[str]] = {}
    for category in CATEGORIES.values():
        for synonym in category.synonyms:
            users.setdefault(synonym, []).append(category.name)
    shared = {s: cats for s, cats in users.items() if len(cats) > 1}
    assert {"table", "chair", "cabinet", "lamp", "screen", "seat"} <= set(shared)
    for synonym, cats in shared.items():
        for a, b in itertools.combinations(cats, 2):
            if not (LEX.covers(a, b) or LEX.covers(b, a)):
                assert LEX.canonical(synonym) not in (a, b), (synonym, cats)
    assert LEX.canonical("table") == "table" and "table" in LEX.generic_of("desk")
    assert LEX.generic_of("coffee table")[:2] == ("low table", "table")


@pytest.mark.parametrize(
    "caption, category, expected",
    [
        ("a table", "desk", True), ("table", "dining table", True), ("a chair", "office chair", True),
        ("a chair", "chair", True), ("a desk", "dining table", False), ("an office chair", "armchair", False),
        ("a vase", "refrigerator", False), ("a table", "television", False), ("a tv", "television", True),
        ("a monitor", "television", True), ("a television", "monitor", False), ("", "desk", False),
    ],
)
def test_names_category(caption, category, expected):
    assert LEX.names_category(caption, category) is expected


def test_coco_classes_are_known_with_indoor_synonyms_mapped():
    for name in COCO_CLASSES:
        assert LEX.is_known(name), name
    assert [LEX.canonical(n) for n in ("tv", "couch", "dining table", "mouse", "remote")] == [
        "television", "sofa", "dining table", "computer mouse", "remote control"]
    assert LEX.names_category("cup", "mug") and not LEX.names_category("mug", "wine glass")


def test_same_object():
    assert LEX.same_object("a couch.", "the sofa") and LEX.same_object("A Mug", "mug")
    assert not LEX.same_object("a table", "a desk") and not LEX.same_object("", "")


def test_part_whole_pairs():
    assert LEX.is_part_of("a fridge handle", "refrigerator")
    assert LEX.is_part_of("drawer", "desk") and LEX.is_part_of("drawer", "filing cabinet")
    assert LEX.is_part_of("cabinet door", "kitchen counter")
    assert LEX.is_part_of("chair leg", "office chair") and LEX.is_part_of("leg", "coffee table")
    assert LEX.is_part_of("drawer", "table")  # some tables (desks) have drawers
    assert not LEX.is_part_of("handle", "sofa") and not LEX.is_part_of("refrigerator", "handle")
    assert not LEX.is_part_of("books", "bookcase") and LEX.occludes_whole("books", "bookcase")
    assert LEX.whole_of("a fridge handle", ["a vase", "a white fridge"]) == "refrigerator"
    assert LEX.whole_of("books", ["bookcase"]) is None
    assert LEX.whole_of("books", ["bookcase"], include_contents=True) == "bookcase"


def test_which_names_can_be_parts():
    assert not LEX.can_be_part("a wooden chair") and not LEX.can_be_part("cup") and not LEX.can_be_part("dining table")
    assert LEX.can_be_part("drawer") and LEX.can_be_part("a fridge handle") and LEX.can_be_part("cabinet door")
    assert LEX.can_be_part("door")  # broader than a part (cabinet door)
    assert LEX.can_be_part("tv")  # narrower than one (a laptop's screen)
    assert LEX.can_be_part("object") and LEX.can_be_part("flange bracket")  # nothing says they cannot be


def test_malformed_lexicon_data_is_refused():
    data = yaml.safe_load(LEXICON_PATH.read_text())
    duplicate = {**data, "concepts": data["concepts"] + [{"name": "settee"}]}
    with pytest.raises(ValueError, match="settee"):
        Lexicon(duplicate)
    cycle = {**data, "concepts": data["concepts"] + [{"name": "x1", "is_a": ["x2"]}, {"name": "x2", "is_a": ["x1"]}]}
    with pytest.raises(ValueError, match="cycle"):
        Lexicon(cycle)
    with pytest.raises(ValueError, match="not concepts"):
        Lexicon({**data, "parts": {"handle": ["spaceship"]}})
    with pytest.raises(ValueError, match="string"):
        LEX.canonical(None)


# Merger ---------------------------------------------------------------------------------


def _merge(captions, reshot, merger=MERGER):
    decision = merger.merge_with_reason(captions, reshot)
    assert merger.merge(captions, reshot) == decision.caption
    return decision


def test_the_merger_is_a_caption_merger_called_rules():
    assert isinstance(MERGER, CaptionMerger) and MERGER.name == "rules"


@pytest.mark.parametrize(
    "captions, reshot, caption",
    [
        (["some white books.", "a white book.", "some books.", "a bookcase and some books."], "a bookcase.", "bookcase"),
        (["a fridge handle", "a handle"], "a refrigerator", "refrigerator"),
        (["a drawer", "a drawer"], "a filing cabinet", "filing cabinet"),
        (["a cabinet door"], "a kitchen counter", "kitchen counter"),
        (["a chair leg", "a backrest"], "an office chair", "office chair"),
    ],
)
def test_part_whole_answers_the_whole(captions, reshot, caption):
    decision = _merge(captions, reshot)
    assert decision.caption == caption and decision.rules[0] == RULE_PART_WHOLE


def test_part_whole_picks_the_most_specific_whole():
    decision = _merge(["a drawer", "a table"], "a desk")
    assert decision.caption == "desk" and decision.rules == (RULE_PART_WHOLE, RULE_SYNONYMS)


def test_size_words_name_the_same_thing():
    decision = _merge(["a small mug", "a large mug"], "a mug")
    assert decision.caption == "mug" and decision.rules == (RULE_SIZE,)
    assert _merge(["a tall white vase"], "a short white vase").caption == "white vase"


def test_disagreeing_modifiers_are_dropped_and_shared_ones_kept():
    decision = _merge(["a white mug", "a white ceramic mug"], "a white plastic mug")
    assert decision.caption == "white mug" and decision.rules == (RULE_MODIFIERS,)
    assert _merge(["a red chair"], "a blue chair").caption == "chair"
    bare = RuleCaptionMerger(RuleMergerConfig(keep_shared_modifiers=False))
    assert _merge(["a white mug"], "a white mug", bare).caption == "mug"


def test_a_shared_modifier_is_not_kept_when_it_changes_the_name():
    # A "table light" is a lamp, but "table" + "lamp" would read as a desk lamp.
    decision = _merge(["a table light"], "a table light")
    assert decision.caption == "lamp" and LEX.canonical("table lamp") == "desk lamp"
    assert _merge(["a white board"], "a white board").caption == "whiteboard"


@pytest.mark.parametrize(
    "captions, reshot, caption",
    [
        (["a couch"], "a sofa", "sofa"),
        (["a table", "a table"], "a desk", "desk"),
        (["a tv", "a television set"], "a monitor", "television"),
        (["a chair", "a seat"], "a swivel chair", "office chair"),
    ],
)
def test_synonyms_give_the_most_specific_common_name(captions, reshot, caption):
    decision = _merge(captions, reshot)
    assert decision.caption == caption and decision.rules == (RULE_SYNONYMS,)


@pytest.mark.parametrize(
    "captions, reshot",
    [(["a vase"], "a refrigerator"), (["an office chair"], "an armchair"), (["a desk", "a dining table"], "a table"),
     (["a handle"], "a sofa")],
)
def test_unrelated_captions_are_invalid(captions, reshot):
    decision = _merge(captions, reshot)
    assert decision.caption == INVALID_CAPTION and decision.rules == (RULE_NO_MATCH,)


def test_majority_overrules_one_outlier_only():
    decision = _merge(["a vase", "a vase", "a refrigerator"], "a vase")
    assert decision.caption == "vase" and decision.rules == (RULE_MAJORITY,)
    assert "refrigerator" in decision.reason
    assert _merge(["an office chair", "a swivel chair", "an armchair"], "a chair").rules == (RULE_MAJORITY, RULE_SYNONYMS)
    # A tie, a group of one and two outliers are not a majority under the default rule.
    assert _merge(["a vase", "a mug", "a mug"], "a vase").caption == INVALID_CAPTION
    assert _merge(["a vase"], "a mug").caption == INVALID_CAPTION
    five = (["a vase", "a vase", "a mug", "a mug"], "a vase")
    assert _merge(*five).caption == INVALID_CAPTION
    assert _merge(*five, RuleCaptionMerger(RuleMergerConfig(max_outliers=2))).caption == "vase"
    assert _merge(["a vase", "a vase", "a mug"], "a vase", RuleCaptionMerger(RuleMergerConfig(max_outliers=0))).caption == INVALID_CAPTION


def test_agreement_single_caption_and_nothing_usable():
    assert _merge(["A mug.", "a mug"], "mug").rules == (RULE_AGREE,)
    single = _merge([], "a tv")
    assert single.caption == "television" and single.rules == (RULE_SINGLE,)
    assert _merge(["a couch"], None).caption == "sofa"
    nothing = _merge([INVALID_CAPTION, ""], INVALID_CAPTION)
    assert nothing.caption == INVALID_CAPTION and nothing.rules == (RULE_NO_CAPTIONS,)
    with pytest.raises(ValueError, match="list of strings"):
        MERGER.merge("a mug", "a mug")
    with pytest.raises(ValueError, match="max_outliers"):
        RuleMergerConfig(max_outliers=-1)


def test_deterministic_and_independent_of_caption_order():
    captions = ["some white books.", "a white book.", "a bookcase and some books.", "a shelf"]
    decisions = {MERGER.merge_with_reason(list(p), "a bookcase") for p in itertools.permutations(captions)}
    assert {d.caption for d in decisions} == {"bookcase"}
    assert {d.rules for d in decisions} == {(RULE_PART_WHOLE, RULE_SYNONYMS)}
