"""Builds the semantics providers a config names (see the table in backend/types.py).

    vlm        captions and background judgement: "embedded" (YOLOX captioner + caption rules,
               CPU, offline), "simulated" (the synthetic world's ground truth with a confusion
               model; simulated captures only), "endpoint" (an OpenAI-compatible VLM)
    llm        caption merging: "rules" (deterministic, the paper's rules) or "endpoint"
    relations  edges: "geometric" (rules on the points) or "endpoint" (an LLM with few-shot examples)

Endpoint providers read their API key from the environment variable the client config names.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Optional

from backend.edges.candidates import EdgeCandidateConfig
from backend.edges.geometric_rules import GeometricRelationJudge, GeometricRuleConfig
from backend.llm.client import ChatClientConfig
from backend.models import ModelsConfig
from backend.semantics.caption_rules import RuleCaptionMerger, RuleMergerConfig
from backend.semantics.detector_captioner import DetectorCaptionerConfig
from backend.types import BackgroundJudge, CaptionMerger, Captioner, ProviderUsage, RelationJudge
from backend.simulated.configs import SimulatedVlmConfig


@dataclass
class SemanticProvidersConfig:
    """Which provider plays each role."""

    vlm: Literal["embedded", "simulated", "endpoint"] = "embedded"
    """Captioner and background judge: embedded (YOLOX, CPU), simulated (synthetic world only) or endpoint."""
    llm: Literal["rules", "endpoint"] = "rules"
    """Caption merger: the deterministic rule engine or an LLM endpoint."""
    relations: Literal["geometric", "endpoint"] = "geometric"
    """Relation judge for edges: geometric rules or an LLM endpoint."""
    simulated_vlm: SimulatedVlmConfig = field(default_factory=SimulatedVlmConfig)
    """The simulated VLM's confusion model."""
    detector_captioner: DetectorCaptionerConfig = field(default_factory=DetectorCaptionerConfig)
    """The embedded captioner (YOLOX-Nano; its ONNX file is --models.yolox-onnx or $RAG3DSG_YOLOX_ONNX)."""
    vlm_endpoint: ChatClientConfig = field(default_factory=ChatClientConfig)
    """The VLM endpoint (GPT-4o by default; vLLM serving LLaVA or Ollama through base_url)."""
    separate_llm_endpoint: bool = False
    """Send merging and relation calls to llm_endpoint (False: they go to vlm_endpoint too)."""
    llm_endpoint: ChatClientConfig = field(default_factory=ChatClientConfig)
    """The LLM endpoint for merging and relations, when separate_llm_endpoint is set."""
    merger_rules: RuleMergerConfig = field(default_factory=RuleMergerConfig)
    """The rule engine's settings."""
    geometric: GeometricRuleConfig = field(default_factory=GeometricRuleConfig)
    """The geometric relation judge's tolerances (its reach of "near" is the build's edge candidate threshold)."""

    def __post_init__(self) -> None:
        for role, value, allowed in (("vlm", self.vlm, ("embedded", "simulated", "endpoint")),
                                     ("llm", self.llm, ("rules", "endpoint")),
                                     ("relations", self.relations, ("geometric", "endpoint"))):
            if value not in allowed:
                raise ValueError(f"SemanticProvidersConfig.{role} must be one of {allowed}, got {value!r}")


@dataclass
class SemanticProviders:
    captioner: Captioner
    background: BackgroundJudge
    merger: CaptionMerger
    relations: RelationJudge
    clients: list = field(default_factory=list)
    """The endpoint clients in use (for usage and provenance)."""
    parallel_calls: int = 1
    """Objects described at once: the endpoint's concurrency limit, 1 for local providers."""

    def names(self) -> dict[str, str]:
        return {"captioner": self.captioner.name, "background": self.background.name,
                "merger": self.merger.name, "relations": self.relations.name}

    def failures(self) -> dict[str, dict[str, int]]:
        """Per role, the answers its provider replaced by a fallback, by kind (endpoint providers count them)."""
        roles = {"captioner": self.captioner, "background": self.background, "merger": self.merger,
                 "relations": self.relations}
        return {role: dict(sorted(p.failures.items())) for role, p in roles.items() if getattr(p, "failures", None)}

    def usage(self) -> ProviderUsage:
        total = ProviderUsage()
        for client in self.clients:
            u = client.usage
            total.calls += u.calls
            total.cached_calls += u.cached_calls
            total.prompt_tokens += u.prompt_tokens
            total.completion_tokens += u.completion_tokens
            total.cost_usd += u.cost_usd
            for role, n in u.by_role.items():
                total.by_role[role] = total.by_role.get(role, 0) + n
        return total


def make_providers(config: SemanticProvidersConfig, simulation=None,
                   edges: Optional[EdgeCandidateConfig] = None, delta_sample: Optional[float] = None,
                   models: Optional[ModelsConfig] = None) -> SemanticProviders:
    """The providers `config` names; "simulated" needs `simulation`, the synthetic world's side
    channel (backend.simulated.truth.SimulationTruth). `edges` and
    `delta_sample`: the build's candidate threshold (BuildConfig.edges, fusion.sample.delta_sample),
    which the geometric judge uses as the reach of "near"; `models`: where the model files are
    (the build's `models`); defaults when None."""
    clients = []
    vlm_client = llm_client = None
    if "endpoint" in (config.vlm, config.llm, config.relations):
        from backend.llm.client import ChatClient

        vlm_client = ChatClient(config.vlm_endpoint)
        llm_client = ChatClient(config.llm_endpoint) if config.separate_llm_endpoint else vlm_client
        clients = [vlm_client] if llm_client is vlm_client else [vlm_client, llm_client]

    if config.vlm == "simulated":
        if simulation is None:
            raise ValueError("the simulated VLM runs only on captures of the synthetic world (no world.json beside the capture); "
                             "use vlm=embedded or vlm=endpoint on real data")
        from backend.simulated.vlm import SimulatedBackgroundJudge, SimulatedCaptioner

        captioner: Captioner = SimulatedCaptioner(simulation, config.simulated_vlm)
        background: BackgroundJudge = SimulatedBackgroundJudge(simulation, config.simulated_vlm)
    elif config.vlm == "embedded":
        from backend.semantics.detector_captioner import DetectorCaptioner, RuleBackgroundJudge

        captioner, background = DetectorCaptioner(config.detector_captioner, models=models), RuleBackgroundJudge()
    else:
        from backend.semantics.endpoint_providers import EndpointBackgroundJudge, EndpointCaptioner

        captioner, background = EndpointCaptioner(vlm_client), EndpointBackgroundJudge(vlm_client)

    if config.llm == "rules":
        merger: CaptionMerger = RuleCaptionMerger(config.merger_rules)
    else:
        from backend.semantics.endpoint_providers import EndpointCaptionMerger

        merger = EndpointCaptionMerger(llm_client)

    if config.relations == "geometric":
        relations: RelationJudge = GeometricRelationJudge(config.geometric, edges, delta_sample)
    else:
        from backend.semantics.endpoint_providers import EndpointRelationJudge

        relations = EndpointRelationJudge(llm_client)
    parallel = vlm_client.config.max_concurrency if config.vlm == "endpoint" else 1
    return SemanticProviders(captioner, background, merger, relations, clients, parallel)
