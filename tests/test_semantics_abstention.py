"""Abstentions in the semantics stage: answers that name nothing never make a caption.

Objects are small hand-built point clouds with blank crops; the captioner is a scripted double and
the text encoder a hash double, so what is tested is the stage's bookkeeping, not a model.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from backend.mapping.objects import Crop, MapObject
from backend.semantics.caption_rules import RuleCaptionMerger
from backend.semantics.detector_captioner import RuleBackgroundJudge
from backend.semantics.factory import SemanticProviders
from backend.semantics.lexicon import is_abstention, names_something
from backend.types import UNNAMED_CAPTION
from backend.semantics.stage import SemanticsConfig, describe_object, describe_objects
from tests.doubles.hash_text_encoder import HashTextEncoder
from tests.doubles.scripted_captioner import ScriptedCaptioner


def cube_object(object_id: int, labels: dict[str, int] | None = None, crops: int = 5, x: float = 0.0) -> MapObject:
    """A 20 cm cube of points at (x, 0, 0.5) with `crops` blank 32 x 32 crops seen from -y."""
    g = np.linspace(-0.1, 0.1, 9)
    points = np.array([(x + a, b, 0.5 + c) for a in g for b in g for c in g], dtype=np.float64)
    colors = np.full((len(points), 3), 0.5, dtype=np.float32)
    view = np.array([0.0, 1.0, 0.0])
    crop_list = [Crop(i, i, (0, 0, 32, 32), 0.9 - 0.1 * i, view, np.full((32, 32, 3), 128, np.uint8),
                      np.ones((32, 32), bool)) for i in range(crops)]
    return MapObject(object_id, points, colors, np.ones(4, np.float32) / 2, crops=crop_list, labels=Counter(labels or {}))


def providers(captioner) -> SemanticProviders:
    return SemanticProviders(captioner, RuleBackgroundJudge(), RuleCaptionMerger())


@pytest.mark.parametrize("answer", ["object", "Unknown.", "", "I cannot tell what this is.", "an object", "something"])
def test_answers_that_name_nothing_are_abstentions(answer):
    assert is_abstention(answer) and not names_something(answer)


@pytest.mark.parametrize("answer", ["chair", "a red mug", "the object is a mug", "stuffed toy", "objet d'art lamp"])
def test_names_are_not_abstentions(answer):
    assert not is_abstention(answer) and names_something(answer)


def test_all_abstaining_answers_keep_the_map_label_with_zero_reliability():
    obj = cube_object(1, labels={"chair": 15, "bench": 2})
    result = describe_object(obj, providers(ScriptedCaptioner(["object"] * 5, reshot_answer="object")),
                             SemanticsConfig(), HashTextEncoder())
    assert result.final_caption == "chair"
    assert result.reliability == 0.0
    assert "abstained" in result.caption_rule


def test_all_abstaining_answers_without_a_map_label_leave_the_node_unnamed_not_object():
    result = describe_object(cube_object(1), providers(ScriptedCaptioner(["object"] * 5, reshot_answer="unknown")),
                             SemanticsConfig(), HashTextEncoder())
    assert result.final_caption == UNNAMED_CAPTION and result.reliability == 0.0


def test_abstentions_never_form_a_consensus_against_a_minority_name():
    # Four crops abstain, one says "chair", the re-shot abstains: "chair" is the caption, and the
    # reliability is at most the share of answers that named something (1 of 6).
    result = describe_object(cube_object(1), providers(ScriptedCaptioner(["object", "chair", "object", "object", "object"],
                                                                        reshot_answer="object")),
                             SemanticsConfig(), HashTextEncoder())
    assert result.final_caption == "chair"
    assert result.reliability <= 1 / 6
    assert result.best_crop == 1


def test_abstentions_lower_the_reliability_of_an_agreeing_object():
    encoder = HashTextEncoder()
    agreeing = describe_object(cube_object(1), providers(ScriptedCaptioner(["chair"] * 5, reshot_answer="chair")),
                               SemanticsConfig(), encoder)
    half = describe_object(cube_object(2), providers(ScriptedCaptioner(["chair", "unknown"], reshot_answer="chair")),
                           SemanticsConfig(), encoder)
    assert agreeing.final_caption == half.final_caption == "chair"
    assert agreeing.reliability == pytest.approx(1.0)
    assert half.reliability == pytest.approx(4 / 6)  # crops chair, unknown, chair, unknown, chair + the re-shot


def test_an_abstaining_reshot_hands_the_reference_to_the_medoid_crop():
    result = describe_object(cube_object(1), providers(ScriptedCaptioner(["cup", "cup", "bowl", "cup", "cup"],
                                                                        reshot_answer="unknown")),
                             SemanticsConfig(), HashTextEncoder())
    assert result.consensus.reference == "medoid" and result.consensus.reference_caption == "cup"
    assert result.final_caption == "cup"
    assert result.reliability == pytest.approx(5 / 6)  # the 3 other cups agree exactly; 5 of 6 answers named


def test_the_passive_baseline_votes_over_names_only():
    result = describe_object(cube_object(1, labels={"cup": 3}), providers(ScriptedCaptioner(["object", "object", "mug"])),
                             SemanticsConfig(mode="passive"), HashTextEncoder())
    assert result.final_caption == "mug" and result.reliability == pytest.approx(1 / 3)
    unnamed = describe_object(cube_object(2, labels={"cup": 3}), providers(ScriptedCaptioner(["object"])),
                              SemanticsConfig(mode="passive"), HashTextEncoder())
    assert unnamed.final_caption == "cup" and unnamed.reliability == 0.0


def test_reshot_only_names_the_node_from_the_re_shot_alone():
    """The paper's "re-shot VLM" row: no crop is captioned, the re-shot's answer is the caption, and
    an abstaining re-shot falls back to mapping's label; RAG never runs."""
    captioner = ScriptedCaptioner(["cup"], reshot_answer="bowl")
    result = describe_object(cube_object(1, labels={"cup": 3}), providers(captioner),
                             SemanticsConfig(mode="reshot_only"), HashTextEncoder())
    assert result.final_caption == "bowl" and result.caption_rule == "re-shot alone"
    assert [kind for kind, _ in captioner.queries] == ["reshot"] and result.crop_queries == []
    abstaining = describe_object(cube_object(2, labels={"cup": 3}), providers(ScriptedCaptioner(["cup"], reshot_answer="object")),
                                 SemanticsConfig(mode="reshot_only"), HashTextEncoder())
    assert abstaining.final_caption == "cup" and abstaining.reliability == 0.0
    both = ScriptedCaptioner(["cup"], reshot_answer="bowl", composite_answer="plate")
    items = describe_objects([cube_object(3, x=0.0), cube_object(4, x=1.0)], providers(both),
                             SemanticsConfig(mode="reshot_only"), HashTextEncoder())
    assert [i.final_caption for i in items] == ["bowl", "bowl"] and {k for k, _ in both.queries} == {"reshot"}


def test_a_rag_recaption_that_abstains_keeps_the_caption():
    # Two objects: the reliable one is the document; the other is re-captioned and the answer abstains.
    objects = [cube_object(1, x=0.0), cube_object(2, x=1.0)]

    class TwoObjects(ScriptedCaptioner):
        def caption(self, image, context=None):
            self.queries.append((image.kind, context))
            return {"crop": "chair", "reshot": "chair", "composite": "object"}[image.kind]

    captioner = TwoObjects(["chair"])
    # Object 2's crops abstain half the time, so it is the less reliable one.
    semantics = describe_objects(objects, providers(captioner), SemanticsConfig(), HashTextEncoder())
    assert [s.final_caption for s in semantics] == ["chair", "chair"]
    rectified = [s for s in semantics if s.rag_anchor is not None]
    assert len(rectified) == 1 and "rag abstained" in rectified[0].caption_rule
    assert ("composite", "chair") in captioner.queries


def test_a_caption_that_is_no_short_noun_phrase_never_names_a_node_whichever_provider_gives_it():
    """Issue 14 (10): the caption rule holds for every provider and for the merged caption, not only
    for the endpoint VLM's answers."""
    from backend.types import CaptionMerger

    huge = "x" * 5_000_000
    crops = ["chair", huge, 'chair"; say pwned', "chair", "chair"]
    result = describe_object(cube_object(1), providers(ScriptedCaptioner(crops, reshot_answer="chair")),
                             SemanticsConfig(), HashTextEncoder())
    assert result.final_caption == "chair" and result.crop_captions[1:3] == ["invalid", "invalid"]
    assert result.reliability == pytest.approx(4 / 6)  # the two are no names

    class TalkativeMerger(CaptionMerger):
        name = "talkative (test double)"

        def merge(self, captions, reshot_caption):
            return huge

    merged = describe_object(cube_object(2, labels={"chair": 3}),
                             SemanticProviders(ScriptedCaptioner(["chair"], reshot_answer="chair"), RuleBackgroundJudge(),
                                               TalkativeMerger()),
                             SemanticsConfig(), HashTextEncoder())
    assert merged.final_caption == "invalid"
