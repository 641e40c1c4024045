"""Relation edges between objects (paper section 3.3): candidate pairs, then a RelationJudge.

`candidate_pairs` finds the pairs close enough to be related under the dynamic threshold;
`GeometricRelationJudge` is the offline default judge (the LLM judge lives with the endpoint
providers in backend.semantics).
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
