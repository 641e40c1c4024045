"""Relation edges between objects (paper section 3.3): candidate pairs, then a RelationJudge.

`candidate_pairs` finds the pairs close enough to be related under the dynamic threshold
(candidates.py); the judges are `GeometricRelationJudge`, the offline default
(geometric_rules.py), and `EndpointRelationJudge`, an LLM (endpoint_judge.py), chosen by
`RelationJudgeConfig` (judges.py); `build_edges` (build.py) runs the stage.
"""

from backend.edges.candidates import (
    CandidatePair,
    EdgeCandidateConfig,
    candidate_pairs,
    find_candidates,
)
from backend.edges.geometric_rules import GeometricRelationJudge, GeometricRuleConfig

__all__ = [
    "CandidatePair",
    "EdgeCandidateConfig",
    "GeometricRelationJudge",
    "GeometricRuleConfig",
    "candidate_pairs",
    "find_candidates",
]
