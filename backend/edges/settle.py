"""What three objects tell that two cannot: the geometric judge's rules 6 and 7 (see geometric_rules).

The pairwise rules answer each pair alone. Two of their errors show only with a third object:

- rule 6, layers: the pairwise rules call a "on" everything whose top lies within the support gap
  of a's bottom under a's footprint. Where that is both b and c, and b itself rests on c, the
  pair (a, b) alone cannot say whether b lies between a and c or only reaches under a's edge at
  c's level. The heights under a can: b's top there either stands a layer's thickness above
  c's, or it does not (`settle_layers`).
- rule 7, parts of one whole: two drawer fronts of one cabinet, one above the other, have the
  upper's bottom on the lower's top, and pairwise the upper is "on" the lower. Where a and b are
  each "part of" the same c, c holds both, and an "on" or "in" between them becomes "near"
  (`settle_parts`).
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

from backend.types import Edge, ObjectSummary

RESTING = ("on", "in")
"""Relations by which one object rests on, or is held by, another (an item "in" a bowl rests on its bottom)."""

SupportTop = Callable[[ObjectSummary, ObjectSummary], Optional[float]]
"""(a, b) -> the height of b's top under a's footprint, None where b has no points there."""


def settle_layers(edges: Sequence[Edge], objects: Sequence[ObjectSummary], support_top: SupportTop,
                  min_layer_m: float) -> list[Edge]:
    """`edges` with, for every a resting on b and on c where b is on c, one of a's two edges made "near":
    the one to c when b's top under a stands at least `min_layer_m` above c's (b carries a), else
    the one to b, unless a is "in" b (containment is its own claim). Edges keep their order."""
    by_id = {o.id: o for o in objects}
    resting = {(e.source, e.target): e.relation for e in edges if e.relation in RESTING}
    carriers: dict[int, list[int]] = {}
    for source, target in resting:
        carriers.setdefault(source, []).append(target)
    demoted: dict[tuple[int, int], str] = {}
    for a, supporters in carriers.items():
        for b in supporters:
            for c in supporters:
                if b == c or resting.get((b, c)) != "on" or resting[(a, c)] != "on":
                    continue
                top_b, top_c = support_top(by_id[a], by_id[b]), support_top(by_id[a], by_id[c])
                if top_b is None or top_c is None:
                    continue
                lift = top_b - top_c
                heights = f"under it {b}'s top (z={top_b:.3f} m) is {lift:+.3f} m from {c}'s (z={top_c:.3f} m)"
                if lift >= min_layer_m:
                    demoted[(a, c)] = (f"layer: {a} rests on {b} and on {c}, which carries {b}; {heights}, at least the "
                                       f"{min_layer_m:.3f} m of a layer: {b} carries {a}, which is near {c}")
                elif resting[(a, b)] == "on":
                    demoted[(a, b)] = (f"layer: {a} rests on {b} and on {c}, which carries {b}; {heights}, less than the "
                                       f"{min_layer_m:.3f} m of a layer: {a} stands on {c} beside {b}")
    return [Edge(e.source, e.target, "near", demoted[(e.source, e.target)]) if (e.source, e.target) in demoted else e
            for e in edges]


def settle_parts(edges: Sequence[Edge]) -> list[Edge]:
    """`edges` with every "on" or "in" between two parts of the same whole made "near" (rule 7)."""
    wholes: dict[int, set[int]] = {}
    for e in edges:
        if e.relation == "part of":
            wholes.setdefault(e.source, set()).add(e.target)
    settled = []
    for e in edges:
        shared = sorted(wholes.get(e.source, set()) & wholes.get(e.target, set()))
        if e.relation in RESTING and shared:
            e = Edge(e.source, e.target, "near",
                     f"parts: {e.source} and {e.target} are both part of {shared[0]}, which holds them; pairwise "
                     f"{e.source} was {e.relation} {e.target} ({e.reason})")
        settled.append(e)
    return settled
