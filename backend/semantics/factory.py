"""Builds the semantics providers a config names (see the table in backend/types.py).

    vlm   captions and background judgement: embedded (YOLOX captioner + caption rules, CPU,
          offline), simulated (the synthetic world's ground truth with a confusion model;
          simulated captures only), endpoint (an OpenAI-compatible VLM)
    llm   caption merging: rules (deterministic, the paper's rules) or endpoint (an LLM)

The relation judge is the edges stage's (backend/edges/judges.py). A provider is chosen by its
config class (`providers.vlm:endpoint`, then `--providers.vlm.endpoint.base-url ...`) and the
config builds it (backend/providers.py). Endpoint providers read their API key from the
environment variable the client config names.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from backend.providers import BuildContext, provider_union
from backend.semantics.caption_rules import RuleMergerConfig
from backend.semantics.detector_captioner import DetectorCaptionerConfig
from backend.semantics.endpoint_providers import EndpointMergerConfig, EndpointVlmConfig
from backend.simulated.configs import SimulatedVlmConfig
from backend.types import BackgroundJudge, CaptionMerger, Captioner, ProviderUsage

VlmConfig = provider_union(DetectorCaptionerConfig, SimulatedVlmConfig, EndpointVlmConfig)
MergerConfig = provider_union(RuleMergerConfig, EndpointMergerConfig)


@dataclass
class SemanticProvidersConfig:
    """Which provider plays each semantics role, with the chosen providers' settings."""

    vlm: VlmConfig = field(default_factory=DetectorCaptionerConfig)
    """Captioner and background judge: embedded (YOLOX-Nano, CPU; its ONNX file is --models.yolox-onnx
    or $RAG3DSG_YOLOX_ONNX), simulated (synthetic world only) or endpoint (GPT-4o, LLaVA on vLLM, Ollama)."""
    llm: MergerConfig = field(default_factory=RuleMergerConfig)
    """Caption merger: rules (the deterministic engine) or endpoint (an LLM; by default the VLM's endpoint)."""


def usage_of(clients) -> ProviderUsage:
    """Endpoint usage summed over clients (calls, cached calls, tokens, cost, calls by role)."""
    total = ProviderUsage()
    for client in clients:
        u = client.usage
        total.calls += u.calls
        total.cached_calls += u.cached_calls
        total.prompt_tokens += u.prompt_tokens
        total.completion_tokens += u.completion_tokens
        total.cost_usd += u.cost_usd
        for role, n in u.by_role.items():
            total.by_role[role] = total.by_role.get(role, 0) + n
    return total


def role_failures(roles: dict) -> dict[str, dict[str, int]]:
    """Per role, the answers its provider replaced by a fallback, by kind (endpoint providers count them)."""
    return {role: dict(sorted(p.failures.items())) for role, p in roles.items() if getattr(p, "failures", None)}


@dataclass
class SemanticProviders:
    captioner: Captioner
    background: BackgroundJudge
    merger: CaptionMerger
    parallel_calls: int = 1
    """Objects described at once: the endpoint's concurrency limit, 1 for local providers."""

    def roles(self) -> dict:
        """Role name -> the provider playing it."""
        return {"captioner": self.captioner, "background": self.background, "merger": self.merger}

    def names(self) -> dict[str, str]:
        return {role: p.name for role, p in self.roles().items()}

    def failures(self) -> dict[str, dict[str, int]]:
        return role_failures(self.roles())


def make_providers(config: SemanticProvidersConfig, context: BuildContext | None = None) -> SemanticProviders:
    """The providers `config` names, built with `context` (models, the synthetic world's side
    channel for the simulated VLM, shared endpoint clients)."""
    context = context if context is not None else BuildContext()
    if isinstance(config.vlm, EndpointVlmConfig):
        context.vlm_endpoint = config.vlm.endpoint  # LLM roles that share it send their calls there
    captioner, background = config.vlm.build(context)
    merger = config.llm.build(context)
    parallel = captioner.client.config.max_concurrency if isinstance(config.vlm, EndpointVlmConfig) else 1
    return SemanticProviders(captioner, background, merger, parallel)
