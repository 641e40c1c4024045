"""The relation judges the edges stage can use (paper section 3.3), chosen like every provider
(backend/providers.py): `relations:geometric` (rules on the points, the offline default) or
`relations:endpoint` (an LLM with the paper's few-shot prompt; by default the VLM's endpoint)."""

from __future__ import annotations

from backend.edges.endpoint_judge import EndpointJudgeConfig
from backend.edges.geometric_rules import GeometricRuleConfig
from backend.providers import provider_union

RelationJudgeConfig = provider_union(GeometricRuleConfig, EndpointJudgeConfig)
