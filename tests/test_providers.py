"""Providers that build themselves (issue 15): each role's field is a union of provider configs,
chosen on the command line as a subcommand, saved and loaded by `kind`, and `--help` stays short."""

from __future__ import annotations

import pytest

from backend.cli import main as rag3dsg
from backend.edges.endpoint_judge import EndpointJudgeConfig, EndpointRelationJudge
from backend.edges.geometric_rules import GeometricRelationJudge, GeometricRuleConfig
from backend.llm.client import ChatClientConfig
from backend.perception.depth_segments import DetectorSegmenterConfig
from backend.perception.sam import SamConfig
from backend.pipeline import BuildConfig
from backend.providers import BuildContext, provider_union
from backend.semantics.caption_rules import RuleMergerConfig
from backend.semantics.endpoint_providers import EndpointMergerConfig, EndpointVlmConfig
from backend.semantics.factory import SemanticProvidersConfig, make_providers
from backend.simulated.configs import SimulatedSegmenterConfig
from shared.config import ConfigError, config_to_dict, load_config, parse_cli, save_config


def test_a_subcommand_chooses_the_provider_and_its_flags_follow(tmp_path):
    config = parse_cli(BuildConfig, ["cap", "perception.segmenter:sam", "--perception.segmenter.device", "cpu",
                                     "--out", str(tmp_path), "relations:endpoint"])
    assert isinstance(config.perception.segmenter, SamConfig) and config.perception.segmenter.device == "cpu"
    assert isinstance(config.relations, EndpointJudgeConfig) and str(config.capture) == "cap"
    default = parse_cli(BuildConfig, ["cap"])
    assert isinstance(default.perception.segmenter, DetectorSegmenterConfig)
    assert isinstance(default.providers.llm, RuleMergerConfig) and isinstance(default.relations, GeometricRuleConfig)


def test_a_saved_config_records_each_provider_by_kind_and_loads_back_equal(tmp_path):
    config = BuildConfig()
    config.perception.segmenter = SimulatedSegmenterConfig(seed=4, split_prob=0.1)
    config.providers.vlm = EndpointVlmConfig(ChatClientConfig(model="llava-test"))
    path = save_config(config, tmp_path / "build_config.yaml")
    assert config_to_dict(config)["perception"]["segmenter"]["kind"] == "simulated"
    assert load_config(BuildConfig, path) == config
    # --config starts from the saved providers; a flag then sets a field of the saved one
    again = parse_cli(BuildConfig, ["--config", str(path), "cap", "--perception.segmenter.seed", "9"])
    assert isinstance(again.perception.segmenter, SimulatedSegmenterConfig) and again.perception.segmenter.seed == 9
    assert again.perception.segmenter.split_prob == 0.1


def test_a_file_may_switch_the_provider_and_an_unknown_kind_is_named(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("perception:\n  segmenter:\n    kind: simulated\n    seed: 2\n")
    loaded = load_config(BuildConfig, path)
    assert loaded.perception.segmenter == SimulatedSegmenterConfig(seed=2)  # the simulated defaults, not yolox's
    path.write_text("perception:\n  segmenter:\n    kind: grounded-sam\n")
    with pytest.raises(ConfigError, match=r"perception.segmenter.kind' must be one of \['yolox\+depth', 'sam', 'simulated'\]"):
        load_config(BuildConfig, path)
    path.write_text("perception:\n  segmenter:\n    kind: sam\n    split_prob: 0.5\n")
    with pytest.raises(ConfigError, match="unknown field 'perception.segmenter.split_prob'"):
        load_config(BuildConfig, path)  # a field of another provider


def test_a_provider_needs_a_kind():
    class Nameless:
        pass

    with pytest.raises(TypeError, match="kind"):
        provider_union(GeometricRuleConfig, Nameless)


def test_llm_roles_share_the_vlm_endpoint_client_unless_told_not_to():
    local = dict(base_url="http://127.0.0.1:9/v1", api_key_env=None, cache_dir=None)  # never called here
    vlm = EndpointVlmConfig(ChatClientConfig(model="llava-test", **local))
    context = BuildContext()
    providers = make_providers(SemanticProvidersConfig(vlm=vlm, llm=EndpointMergerConfig()), context)
    judge = EndpointJudgeConfig().build(context)
    assert isinstance(judge, EndpointRelationJudge)
    assert providers.captioner.client is providers.merger.client is judge.client
    assert len(context.clients()) == 1
    own = EndpointJudgeConfig(share_vlm_endpoint=False, endpoint=ChatClientConfig(model="other", **local)).build(context)
    assert own.client is not providers.captioner.client and len(context.clients()) == 2
    assert isinstance(GeometricRuleConfig().build(BuildContext()), GeometricRelationJudge)


def test_build_help_is_a_short_summary_and_help_all_shows_the_chosen_providers_flags(capsys):
    assert rag3dsg(["build", "--help"]) == 0
    summary = capsys.readouterr().out
    assert len(summary.splitlines()) < 120
    assert "CAPTURE" in summary.splitlines()[0] and "perception.segmenter" in summary and "--help-all" in summary
    assert "yolox+depth (current) | sam | simulated" in summary
    assert rag3dsg(["build", "--help-all"]) == 0
    full = capsys.readouterr().out
    assert "--perception.segmenter.yolox.score-threshold" in full and "--perception.segmenter.points-per-side" not in full
    assert rag3dsg(["build", "cap", "perception.segmenter:sam", "--help-all"]) == 0
    sam = capsys.readouterr().out
    assert "--perception.segmenter.points-per-side" in sam and "--perception.segmenter.yolox.score-threshold" not in sam
