"""One place per knob (issue 15, point 3): a setting that several components use lives in one
config field, and the build hands its value to the others instead of keeping copies."""

from __future__ import annotations

import dataclasses
import typing

import pytest

import backend.pipeline as pipeline
from backend.pipeline import BuildConfig


def field_paths(cls: type, prefix: str = "") -> list[tuple[str, type]]:
    """(dotted path, owning dataclass) of every init field under dataclass `cls`, nested ones included."""
    found = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        path = f"{prefix}{f.name}"
        found.append((path, cls))
        annotation = hints[f.name]
        candidates = [annotation, *typing.get_args(annotation)]
        for sub in candidates:
            if isinstance(sub, type) and dataclasses.is_dataclass(sub):
                found.extend(field_paths(sub, path + "."))
    return found


PATHS = field_paths(BuildConfig)


def paths_named(name: str) -> list[str]:
    return [path for path, _ in PATHS if path.rsplit(".", 1)[-1] == name]


@pytest.mark.parametrize("knob, home", [
    ("delta_sample", "fusion.sample.delta_sample"),
    ("gap_multiple", "edges.gap_multiple"),
    ("floor_m", "edges.floor_m"),
    ("max_pairs_per_object", "edges.max_pairs_per_object"),
])
def test_each_shared_knob_has_one_field(knob, home):
    assert paths_named(knob) == [home]


def test_no_config_class_appears_twice_for_the_edge_threshold():
    from backend.edges.candidates import EdgeCandidateConfig

    assert [path for path, owner in PATHS if owner is EdgeCandidateConfig] == [
        "edges.gap_multiple", "edges.floor_m", "edges.max_pairs_per_object"]


def owners_of(cls: type) -> list[str]:
    """Dotted paths of the fields typed `cls` (the places a config class is held)."""
    hints = {}
    found = []
    for path, owner in PATHS:
        if owner not in hints:
            hints[owner] = typing.get_type_hints(owner)
        annotation = hints[owner][path.rsplit(".", 1)[-1]]
        if cls in (annotation, *typing.get_args(annotation)):
            found.append(path)
    return found


def test_each_model_has_one_config_field_and_the_registry_names_it():
    from backend.models import REGISTRY, ModelsConfig, TextEncoderConfig

    assert owners_of(ModelsConfig) == ["models"]
    assert owners_of(TextEncoderConfig) == ["models.minilm"]  # the MiniLM encoder: one config, not one per user
    for knob in ("yolox_onnx", "sam_checkpoint", "clip_checkpoint", "cache_dir"):
        # (an endpoint's cache_dir, providers.*.endpoint or relations.endpoint, is the LLM answer cache, another knob)
        assert [p for p in paths_named(knob) if not p.startswith(("providers.", "relations."))] == [f"models.{knob}"], knob
    # No component keeps a model location of its own.
    for stale in ("model_path", "checkpoint", "download_url", "sha256", "text"):
        assert paths_named(stale) == [], stale
    flags = {"--" + path.replace("_", "-") for path, _ in PATHS}
    for entry in REGISTRY:
        assert entry.knob in flags, entry


def test_the_build_hands_the_mapping_delta_sample_to_candidates_and_the_judge(monkeypatch):
    seen = {}

    def fake_make_providers(config, context):
        seen["providers"] = (context.edges, context.delta_sample, context.models)
        return None

    def fake_build_edges(objects, semantics, judge, config, delta_sample, progress=None):
        seen["edges"] = (config, delta_sample)
        seen["judge"] = (judge.proximity, judge.delta_sample)
        return []

    monkeypatch.setattr(pipeline, "make_providers", fake_make_providers)
    monkeypatch.setattr(pipeline, "build_edges", fake_build_edges)
    monkeypatch.setattr(pipeline, "describe_objects", lambda *args: [])
    monkeypatch.setattr("backend.perception.embedding.TextEncoder", lambda config: seen.setdefault("text", config))
    config = BuildConfig()
    config.fusion.sample.delta_sample = 0.02
    pipeline.run_semantics([], config, None)
    assert seen["providers"] == (config.edges, 0.02, config.models) and seen["edges"] == (config.edges, 0.02)
    assert seen["judge"] == (config.edges, 0.02)  # the geometric judge's reach of "near" is the same knob
    assert seen["text"] is config.models.minilm
