"""Caption uncertainty: similarities, KMeans consensus (real scikit-learn), reliability, ablation helpers."""

from __future__ import annotations

import numpy as np
import pytest

from backend.types import INVALID_CAPTION
from backend.semantics.uncertainty import (
    UncertaintyConfig,
    cluster_similarities,
    consensus_without_reshot,
    estimate_reliability,
    passive_majority_caption,
)
from tests.doubles.fixed_text_encoder import FixedTextEncoder

CONFIG = UncertaintyConfig()


def _encoder_for(similarities):
    captions = [f"caption {i}" for i in range(len(similarities))]
    return captions, FixedTextEncoder.with_similarities("reshot", dict(zip(captions, similarities)))


def test_hand_made_set_gives_the_high_cluster_and_its_mean():
    captions, encoder = _encoder_for([0.9, 0.88, 0.2, 0.15, 0.5])
    result = estimate_reliability(captions, "reshot", encoder, CONFIG)
    np.testing.assert_allclose(result.similarities, [0.9, 0.88, 0.2, 0.15, 0.5], atol=1e-6)
    assert result.consensus_indices == (0, 1)
    assert result.consensus_captions == ["caption 0", "caption 1"]
    assert result.reliability == pytest.approx(0.89, abs=1e-6)
    assert result.uncertainty == pytest.approx(0.11, abs=1e-6)
    # Clusters renumbered by falling mean: {0, 1} -> 0, {4} -> 1, {2, 3} -> 2.
    assert result.labels.tolist() == [0, 0, 2, 2, 1]
    assert result.reshot_caption == "reshot" and result.reference == "reshot"


@pytest.mark.parametrize(
    "similarities, consensus",
    [
        ([0.95, 0.1, 0.12, 0.11, 0.5, 0.52], (0,)),
        ([0.8, 0.82, 0.79, 0.3, 0.1], (0, 1, 2)),
        ([0.1, 0.7, 0.72, 0.4, 0.42, 0.12], (1, 2)),
    ],
)
def test_consensus_is_the_cluster_of_highest_mean(similarities, consensus):
    labels, found, reliability = cluster_similarities(np.array(similarities), CONFIG)
    assert found == consensus
    assert reliability == pytest.approx(np.mean([similarities[i] for i in consensus]))
    means = [np.mean(np.array(similarities)[labels == c]) for c in range(labels.max() + 1)]
    assert means == sorted(means, reverse=True)


def test_no_crop_captions_means_no_consensus_and_zero_reliability():
    encoder = FixedTextEncoder({"reshot": [1.0, 0.0]})
    result = estimate_reliability([], "reshot", encoder, CONFIG)
    assert result.consensus_indices == () and result.reliability == 0.0
    assert result.labels.size == 0 and encoder.calls == []


def test_one_caption_is_its_own_consensus():
    captions, encoder = _encoder_for([0.3])
    result = estimate_reliability(captions, "reshot", encoder, CONFIG)
    assert result.consensus_indices == (0,) and result.reliability == pytest.approx(0.3, abs=1e-6)


def test_two_captions_keep_the_more_similar_one():
    captions, encoder = _encoder_for([0.4, 0.7])
    result = estimate_reliability(captions, "reshot", encoder, CONFIG)
    assert result.consensus_indices == (1,) and result.reliability == pytest.approx(0.7, abs=1e-6)


def test_all_equal_similarities_form_one_cluster():
    labels, consensus, reliability = cluster_similarities(np.full(5, 0.6), CONFIG)
    assert consensus == (0, 1, 2, 3, 4) and labels.tolist() == [0] * 5
    assert reliability == pytest.approx(0.6)


def test_fewer_distinct_values_than_clusters_uses_fewer_clusters():
    labels, consensus, reliability = cluster_similarities(np.array([0.9, 0.2, 0.9, 0.2]), CONFIG)
    assert consensus == (0, 2) and labels.tolist() == [0, 1, 0, 1]
    assert reliability == pytest.approx(0.9)


def test_same_input_same_answer_and_order_does_not_matter():
    similarities = np.array([0.61, 0.64, 0.35, 0.33, 0.9, 0.05, 0.5])
    first = cluster_similarities(similarities, CONFIG)
    again = cluster_similarities(similarities, CONFIG)
    assert first[0].tolist() == again[0].tolist() and first[1:] == again[1:]
    permutation = np.random.default_rng(7).permutation(similarities.size)
    shuffled = cluster_similarities(similarities[permutation], CONFIG)
    assert sorted(permutation[list(shuffled[1])].tolist()) == list(first[1])
    assert shuffled[2] == pytest.approx(first[2])


def test_without_reshot_the_medoid_is_the_reference():
    # "chair" is close to both others; "vase" to none.
    encoder = FixedTextEncoder({
        "vase": [0.0, 0.0, 1.0],
        "office chair": [1.0, 0.0, 0.0],
        "chair": [0.8, 0.6, 0.0],
        "seat": [0.28, 0.96, 0.0],
    })
    result = consensus_without_reshot(["vase", "office chair", "chair", "seat"], encoder, CONFIG)
    assert result.reference == "medoid" and result.reference_caption == "chair"
    assert result.reshot_caption is None
    assert result.crop_captions == ["vase", "office chair", "seat"]
    np.testing.assert_allclose(result.similarities, [0.0, 0.8, 0.8], atol=1e-6)
    assert result.consensus_captions == ["office chair", "seat"]
    assert result.reliability == pytest.approx(0.8, abs=1e-6)


def test_without_reshot_ties_go_to_the_more_confident_crop_and_one_caption_has_no_consensus():
    encoder = FixedTextEncoder({"a": [1.0, 0.0], "b": [1.0, 0.0]})
    assert consensus_without_reshot(["a", "b"], encoder, CONFIG).reference_caption == "a"
    single = consensus_without_reshot(["a"], encoder, CONFIG)
    assert single.reference_caption == "a" and single.consensus_indices == () and single.reliability == 0.0
    with pytest.raises(ValueError, match="at least one"):
        consensus_without_reshot([], encoder, CONFIG)


@pytest.mark.parametrize(
    "captions, expected",
    [
        (["a chair", "a vase", "a vase"], "a vase"),
        (["a chair", "a vase", "a table"], "a chair"),
        (["A chair.", "a vase", "chair"], "A chair."),
        (["a chair", "a vase", "a table", "a vase"], "a chair"),
        ([], INVALID_CAPTION),
    ],
)
def test_passive_majority_of_the_top_three(captions, expected):
    assert passive_majority_caption(captions) == expected


def test_bad_input_is_refused():
    _, encoder = _encoder_for([0.5])
    with pytest.raises(ValueError, match="list of strings"):
        estimate_reliability("caption 0", "reshot", encoder, CONFIG)
    with pytest.raises(ValueError, match="n_clusters"):
        UncertaintyConfig(n_clusters=0)
    with pytest.raises(ValueError, match="finite"):
        cluster_similarities(np.array([0.5, np.nan]), CONFIG)

    class WrongShape:
        def encode(self, texts):
            return np.ones((1, 3))

    with pytest.raises(ValueError, match="shape"):
        estimate_reliability(["x", "y"], "z", WrongShape(), CONFIG)


@pytest.mark.slow
def test_minilm_similarities_follow_meaning():
    from backend.perception.embedding import TextEncoder

    result = estimate_reliability(["swivel chair", "refrigerator"], "office chair", TextEncoder(), CONFIG)
    assert result.similarities[0] > result.similarities[1]
    assert result.consensus_captions == ["swivel chair"]
