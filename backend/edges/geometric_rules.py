"""The offline relation judge: support, containment, part-whole and proximity from geometry.

`GeometricRelationJudge` answers the paper's edge question (one of RELATIONS for a pair a, b)
from the two objects' map-frame points and axis-aligned boxes, z up. The rules, tried in this
order (the first that holds wins, a before b at each step):

1. part of: a is a thin attachment on a vertical face of b, and a's caption does not name a whole
   thing (`named_wholes_are_not_parts`: a chair pushed against a table is no part of it). Along a
   horizontal axis, the middle of a's points (`part_core_percentiles`: depth noise spreads a thin
   front into a slab) lies within `flush_tolerance_m` of one of b's side faces (b's
   `bottom_percentile` or `top_percentile` along that axis; outside it like a handle standing off a
   fridge door, or just inside it like a drawer front set into a desk), that middle is at most
   `part_thickness_ratio` as thick as b's box along that axis, a's extent along the two other axes
   (between the same percentiles) lies within b's box (expanded by the tolerance), a reaches below
   b's top (it hangs on the side rather than lying on the top near an edge), and a's points touch
   b's (within the contact distance). Limits: an attachment on top of b (a lamp's shade) or one
   that sticks out beyond b's outline is not found; a thin, separate object pushed flush against a
   cabinet's side (a tray leaning on it) is called a part. Order matters: a drawer front is also
   mostly inside a desk's box, so part-of is tried before containment.
2. in: at least `inside_fraction` of a's points lie in b's box (grown by the flush tolerance
   sideways and downwards, not upwards), b's box is at least `container_volume_ratio` times a's,
   and a is supported by b's points (rule 3's support test without the footprint requirement)
   below b's top (an item resting on b's top surface is "on" b), and b encloses a: b covers a
   from above (`min_enclosing_points` of b's points over a's footprint, above a's top: the board
   of a shelf), or b rises beside a on at least `min_enclosing_sides` of its four sides (that many
   points of b higher than a's bottom + `enclosing_height` of a's height, within
   `enclosing_reach_m` beyond that side of a's footprint: a bowl's rim, a box's walls, a shelf's
   sides and back). The support test tells a cup standing on a shelf board from a chair pushed
   under a desk, which is inside the desk's box but stands on the floor; the enclosure test tells
   a cup in a bowl from a cup on a table whose box clutter raised. On the 7-Scenes kitchen every
   mug and book on the table came out "in" it: the table's cloud holds depth of the mugs
   themselves (colour and depth are misregistered) beside each mug, but on one side only.
   Limit: an item in a container whose floor was never observed is not "in".
3. on: a rests on b: the bottom of a (its `bottom_percentile` z) is within `support_gap_m` of
   the top of b's points under a's footprint (their `top_percentile` z, among those not above
   a's bottom + the gap), a's and b's footprints overlap by `footprint_overlap` of a's
   footprint, at least `above_fraction` of a's points are above b's supporting top, and b does
   not pass through a: at most `max_crossing_fraction` of b's points under a's footprint lie
   within a's own height (above a's bottom + the gap, up to a's top). Without that test, a chair
   pushed under the 7-Scenes table, whose back's top is all that shows above the far edge, rested
   on a few of the table's lower points there and came out "on" it, while the table's top ran
   through the chair's height. Rule 2's support test is the same one.
4. near: the clouds come within the candidate threshold (backend.edges.candidates) but no rule
   above holds. The judge is given that threshold when it is built (the build's `edges` config and
   the mapping's delta_sample), so "near" reaches exactly as far as the candidate search.
5. none: farther apart than that.

6. layers, once every pair is answered (`settle`, backend/edges/settle.py): where a rests on both
   b and c and b rests on c, the heights under a say which one carries it. If b's top there
   stands at least `min_layer_m` above c's, b lies between them and a's edge to c becomes "near"
   (an orange in a thin-bottomed bowl on a counter rested on the counter too, within the support
   gap); if not, b's points under a are at c's level and a's edge to b becomes "near" (on the
   7-Scenes kitchen a mug standing beside a stack of papers, and one stack beside the other,
   came out "on" the stack, whose cloud ran out onto the table around them).
7. parts of one whole, after rule 6 (`settle`): an "on" or "in" between two objects that are each
   "part of" the same third becomes "near", since that whole holds both (the demo office's
   drawer fronts, each one's bottom on the top of the one below, came out "on" each other).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.spatial import cKDTree

from backend.edges.candidates import EdgeCandidateConfig, cloud_distance, mapping_delta_sample
from backend.edges.settle import settle_layers, settle_parts
from backend.semantics.lexicon import can_be_part
from backend.types import Edge, ObjectSummary, RelationAnswer, RelationJudge
from shared.errors import ConfigError


@dataclass
class GeometricRuleConfig:
    """Tolerances of the geometric relation rules (metres and fractions)."""

    kind: ClassVar[str] = "geometric"

    support_gap_m: float = 0.03
    """Largest vertical gap, metres, between a's bottom and b's top for "a on b" (depth noise of a few cm)."""
    bottom_percentile: float = 2.0
    """Percentile of a's point heights taken as its bottom (a low one ignores a few stray points)."""
    top_percentile: float = 98.0
    """Percentile of the heights of b's supporting points (under a's footprint) taken as b's top."""
    footprint_margin_m: float = 0.01
    """Margin, metres, by which a's footprint is grown when collecting b's points under it."""
    min_support_points: int = 3
    """Fewest points of b under a's footprint that can carry a."""
    footprint_overlap: float = 0.3
    """Smallest share of a's footprint (box, xy) that b's footprint must cover for "a on b"."""
    above_fraction: float = 0.8
    """Smallest share of a's points above b's supporting top (less the gap) for "a on b"."""
    max_crossing_fraction: float = 0.5
    """Largest share of b's points under a's footprint that may lie within a's own height (above
    a's bottom + support_gap_m, up to a's top) for a to rest on b ("on", and "in"'s support test).
    More than that, and b's surface runs through a rather than under it. On the 7-Scenes kitchen
    the mugs and books on the table have 0.00-0.23 (misregistered depth of the mug in the table's
    cloud), the two chairs pushed under it 0.91-0.98; 1 disables the test."""
    settle_layers: bool = True
    """Apply rule 6 (layers) once every pair is answered; False leaves those answers as they are."""
    settle_parts: bool = True
    """Apply rule 7 (parts of one whole hold nothing of each other) after rule 6."""
    min_layer_m: float = 0.01
    """Where a rests on b and on c and b rests on c (rule 6), how far b's top under a must stand above
    c's for b to lie between them, metres: thinner than about the depth noise at a table's distance
    (a centimetre), a layer cannot be told from the surface under it."""
    inside_fraction: float = 0.6
    """Smallest share of a's points inside b's box (grown by flush_tolerance_m, except upwards) for "a in b"."""
    container_volume_ratio: float = 3.0
    """b's box volume must be at least this multiple of a's for "a in b" ("b clearly larger")."""
    enclosing_reach_m: float = 0.15
    """How far, metres, beyond a's footprint b's enclosing points (walls, rim, the board above) are looked for, for "a in b"."""
    enclosing_height: float = 0.5
    """b's enclosing points are higher than a's bottom by at least this share of a's height (and the support gap)."""
    min_enclosing_points: int = 10
    """Fewest points of b that make a side (or the cover above) enclose a, for "a in b"."""
    min_enclosing_sides: int = 3
    """Sides of a's footprint (of four) that b must rise beside for "a in b", unless b covers a from above."""
    flush_tolerance_m: float = 0.03
    """How far, metres, a's box may be from b's side face (either side) to count as flush with it."""
    part_thickness_ratio: float = 0.15
    """a's thickness across b's side face, as a share of b's extent along that axis, at most this for "a part of b"."""
    contact_distance_m: float = 0.02
    """Points of a and b this close, metres, touch (part-of needs contact)."""
    part_core_percentiles: tuple[float, float] = (25.0, 75.0)
    """For "a part of b", a's thickness across b's face and its place against it are measured between
    these percentiles of a's points: depth noise and drift thicken a thin front seen from a few
    metres into a slab 20-30 cm deep (the office's filing-cabinet drawers), its middle half stays thin."""

    named_wholes_are_not_parts: bool = True
    """A node whose caption the lexicon knows as a whole thing, never listed as a part of anything
    (a chair, a cup: `Lexicon.can_be_part`), is never called a part of another, however flush it
    stands against it: on the 7-Scenes kitchen two chairs pushed against the table's side came
    out "part of" it. Unknown captions and abstentions are left to the geometry."""

    def __post_init__(self) -> None:
        low, high = self.part_core_percentiles
        if not 0.0 <= low < high <= 100.0:
            raise ConfigError(f"GeometricRuleConfig.part_core_percentiles must satisfy 0 <= low < high <= 100, got {self.part_core_percentiles}")
        for name in ("support_gap_m", "footprint_margin_m", "flush_tolerance_m", "contact_distance_m", "enclosing_reach_m",
                     "min_layer_m"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"GeometricRuleConfig.{name} must be >= 0 metres, got {getattr(self, name)}")
        for name in ("footprint_overlap", "above_fraction", "inside_fraction", "part_thickness_ratio",
                     "max_crossing_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"GeometricRuleConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("bottom_percentile", "top_percentile"):
            if not 0.0 <= getattr(self, name) <= 100.0:
                raise ConfigError(f"GeometricRuleConfig.{name} must be in [0, 100], got {getattr(self, name)}")
        if not 1 <= self.min_enclosing_sides <= 4:
            raise ConfigError(f"GeometricRuleConfig.min_enclosing_sides must be 1..4, got {self.min_enclosing_sides}")
        if self.enclosing_height < 0 or self.min_enclosing_points < 0:
            raise ConfigError(f"GeometricRuleConfig.enclosing_height and min_enclosing_points must be >= 0, got "
                             f"{self.enclosing_height}, {self.min_enclosing_points}")
        if self.min_support_points < 1:
            raise ConfigError(f"GeometricRuleConfig.min_support_points must be >= 1, got {self.min_support_points}")
        if not self.container_volume_ratio >= 1.0:
            raise ConfigError(f"GeometricRuleConfig.container_volume_ratio must be >= 1, got {self.container_volume_ratio}")

    def build(self, context: "BuildContext") -> "GeometricRelationJudge":
        """The judge; its reach of "near" is the build's edge candidate threshold."""
        return GeometricRelationJudge(self, context.edges, context.delta_sample)


@dataclass
class _Body:
    """One object's points and the box they span."""

    id: int
    points: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def of(cls, obj: ObjectSummary) -> _Body:
        if obj.points is None:
            raise ValueError(f"object {obj.id}: the geometric relation judge needs its points, got None")
        pts = np.asarray(obj.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"object {obj.id}: points must be a non-empty N x 3 array, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError(f"object {obj.id}: points contain NaN or inf")
        return cls(obj.id, pts, pts.min(axis=0), pts.max(axis=0))

    @property
    def extent(self) -> np.ndarray:
        return self.hi - self.lo

    def volume(self) -> float:
        return float(np.prod(np.maximum(self.extent, 1e-3)))


@dataclass
class _Support:
    """How b carries a: the heights compared and the footprint shared."""

    bottom: float
    top: float
    n_points: int
    overlap: float
    above: float
    crossing: float
    """Share of b's points under a's footprint that lie within a's own height (see max_crossing_fraction)."""


def _interval_gap(lo_a: float, hi_a: float, plane: float) -> float:
    """Distance from a plane coordinate to the interval [lo_a, hi_a] (0 when it lies inside)."""
    return max(lo_a - plane, plane - hi_a, 0.0)


class GeometricRelationJudge(RelationJudge):
    """Offline default RelationJudge: rules on points and boxes (see the module docs); no model."""

    name = "geometric-rules"

    def __init__(self, config: GeometricRuleConfig | None = None, proximity: EdgeCandidateConfig | None = None,
                 delta_sample: float | None = None) -> None:
        """`proximity` and `delta_sample`: the candidate threshold, reused as the reach of "near" (the
        build passes its `edges` config and the mapping's SampleConfig.delta_sample; defaults when None)."""
        self.config = config or GeometricRuleConfig()
        self.proximity = proximity or EdgeCandidateConfig()
        self.delta_sample = mapping_delta_sample(delta_sample)

    def relate(self, a: ObjectSummary, b: ObjectSummary) -> RelationAnswer:
        body_a, body_b = _Body.of(a), _Body.of(b)
        reach = float(self.proximity.threshold(body_a.extent, body_b.extent, self.delta_sample))
        small, large = sorted((body_a.points, body_b.points), key=len)
        # Beyond the reach every rule fails, so the search may stop there (inf = farther).
        distance = cloud_distance(small, large, bound=max(reach, self.config.contact_distance_m), tree_b=cKDTree(large))
        for first, second, forward, caption in ((body_a, body_b, True, a.caption), (body_b, body_a, False, b.caption)):
            if self.config.named_wholes_are_not_parts and not can_be_part(caption):
                continue
            reason = self._part_of(first, second, distance)
            if reason:
                return RelationAnswer("a part of b" if forward else "b part of a", reason)
        for first, second, forward in ((body_a, body_b, True), (body_b, body_a, False)):
            reason = self._inside(first, second)
            if reason:
                return RelationAnswer("a in b" if forward else "b in a", reason)
        for first, second, forward in ((body_a, body_b, True), (body_b, body_a, False)):
            reason = self._on(first, second)
            if reason:
                return RelationAnswer("a on b" if forward else "b on a", reason)
        if distance <= reach:
            return RelationAnswer("near", f"proximity: closest points {distance:.3f} m apart, within the {reach:.3f} m threshold; no support, containment or attachment")
        return RelationAnswer("none", f"none: closest points farther apart than the {reach:.3f} m threshold")

    def settle(self, edges: list[Edge], objects: list[ObjectSummary]) -> list[Edge]:
        """Rules 6 and 7 (see the module docs) over the scene's edges."""
        settled = list(edges)
        if self.config.settle_layers:
            settled = settle_layers(settled, objects, self.support_top, self.config.min_layer_m)
        if self.config.settle_parts:
            settled = settle_parts(settled)
        return settled

    def support_top(self, a: ObjectSummary, b: ObjectSummary) -> float | None:
        """The height of b's top under a's footprint (rule 3's), or None where b has no points there."""
        support = self._support(_Body.of(a), _Body.of(b))
        return None if support is None else support.top

    # rules ------------------------------------------------------------------------------
    def _support(self, a: _Body, b: _Body) -> _Support | None:
        """The heights of a's bottom and of b's top under a's footprint, or None without such points of b."""
        cfg = self.config
        bottom = float(np.percentile(a.points[:, 2], cfg.bottom_percentile))
        margin = cfg.footprint_margin_m
        xy = b.points[:, :2]
        footprint = np.all((xy >= a.lo[:2] - margin) & (xy <= a.hi[:2] + margin), axis=1)
        z = b.points[:, 2]
        under = footprint & (z <= bottom + cfg.support_gap_m)
        n_under = int(np.count_nonzero(under))
        if n_under < cfg.min_support_points:
            return None
        a_top = float(np.percentile(a.points[:, 2], cfg.top_percentile))
        through = np.count_nonzero(footprint & (z > bottom + cfg.support_gap_m) & (z <= a_top))
        crossing = through / (through + n_under)
        top = float(np.percentile(b.points[under, 2], cfg.top_percentile))
        shared = np.maximum(0.0, np.minimum(a.hi[:2], b.hi[:2]) - np.maximum(a.lo[:2], b.lo[:2]))
        area_a = float(np.prod(np.maximum(a.extent[:2], 1e-6)))
        overlap = float(np.prod(shared)) / area_a
        above = float(np.mean(a.points[:, 2] >= top - cfg.support_gap_m))
        return _Support(bottom, top, n_under, min(overlap, 1.0), above, crossing)

    def _rests_on(self, support: _Support | None) -> bool:
        return (support is not None and abs(support.bottom - support.top) <= self.config.support_gap_m
                and support.crossing <= self.config.max_crossing_fraction)

    def _on(self, a: _Body, b: _Body) -> str:
        cfg = self.config
        s = self._support(a, b)
        if not self._rests_on(s) or s.overlap < cfg.footprint_overlap or s.above < cfg.above_fraction:
            return ""
        return (f"support: bottom of {a.id} at z={s.bottom:.3f} m rests on the top of {b.id} at z={s.top:.3f} m "
                f"(gap {abs(s.bottom - s.top):.3f} <= {cfg.support_gap_m:.3f} m, {s.n_points} points under it), "
                f"footprint overlap {s.overlap:.2f}, {s.above:.0%} of {a.id} above, "
                f"{s.crossing:.0%} of {b.id}'s points under it within its height")

    def _inside(self, a: _Body, b: _Body) -> str:
        cfg = self.config
        tol = cfg.flush_tolerance_m
        # b's box grows by the tolerance sideways and downwards but not upwards: a plate lying on a
        # counter is within a tolerance of the counter's box, yet on it, not in it.
        grow_hi = np.array([tol, tol, 0.0])
        inside = float(np.mean(np.all((a.points >= b.lo - tol) & (a.points <= b.hi + grow_hi), axis=1)))
        ratio = b.volume() / a.volume()
        if inside < cfg.inside_fraction or ratio < cfg.container_volume_ratio:
            return ""
        s = self._support(a, b)
        if not self._rests_on(s) or s.top >= b.hi[2] - cfg.support_gap_m:
            return ""
        sides, covered = self._enclosure(a, b, s.bottom)
        if not covered and sides < cfg.min_enclosing_sides:
            return ""
        enclosure = "covered from above" if covered else f"enclosed on {sides} sides"
        return (f"containment: {inside:.0%} of {a.id} inside the box of {b.id}, box volume ratio {ratio:.1f}, "
                f"resting on {b.id} at z={s.top:.3f} m (bottom z={s.bottom:.3f} m), {enclosure} by {b.id}")

    def _enclosure(self, a: _Body, b: _Body, bottom: float) -> tuple[int, bool]:
        """(sides of a's footprint that b rises beside, whether b covers a from above); see rule 2."""
        cfg = self.config
        xy, z = b.points[:, :2], b.points[:, 2]
        over = np.all((xy >= a.lo[:2]) & (xy <= a.hi[:2]), axis=1)
        covered = int(np.count_nonzero(over & (z > a.hi[2] + cfg.support_gap_m))) >= cfg.min_enclosing_points
        rising = z > bottom + max(cfg.enclosing_height * float(a.extent[2]), cfg.support_gap_m)
        reach = cfg.enclosing_reach_m
        sides = 0
        for axis in (0, 1):
            other = 1 - axis
            across = (xy[:, other] >= a.lo[other] - reach) & (xy[:, other] <= a.hi[other] + reach)
            below = (xy[:, axis] < a.lo[axis]) & (xy[:, axis] >= a.lo[axis] - reach)
            above = (xy[:, axis] > a.hi[axis]) & (xy[:, axis] <= a.hi[axis] + reach)
            for side in (below, above):
                sides += int(np.count_nonzero(side & across & rising) >= cfg.min_enclosing_points)
        return sides, covered

    def _part_of(self, a: _Body, b: _Body, distance: float) -> str:
        cfg = self.config
        tol = cfg.flush_tolerance_m
        # Something lying on b's top near its edge (a remote by a counter's front) is "on", not a part.
        if distance > cfg.contact_distance_m or a.lo[2] >= b.hi[2] - tol:
            return ""
        core_lo, core_hi = np.percentile(a.points, cfg.part_core_percentiles, axis=0)
        outline_lo, outline_hi = np.percentile(a.points, (cfg.bottom_percentile, cfg.top_percentile), axis=0)
        for axis in (0, 1):
            thickness = float(core_hi[axis] - core_lo[axis])
            if thickness > cfg.part_thickness_ratio * float(b.extent[axis]):
                continue
            others = [k for k in range(3) if k != axis]
            within = all(outline_lo[k] >= b.lo[k] - tol and outline_hi[k] <= b.hi[k] + tol for k in others)
            if not within:
                continue
            face_lo, face_hi = np.percentile(b.points[:, axis], (cfg.bottom_percentile, cfg.top_percentile))
            for side, plane in (("min", face_lo), ("max", face_hi)):
                gap = _interval_gap(float(core_lo[axis]), float(core_hi[axis]), float(plane))
                if gap <= tol:
                    name = "xyz"[axis]
                    return (f"part-whole: {a.id} is flush with the {side}-{name} side face of {b.id} "
                            f"(gap {gap:.3f} <= {tol:.3f} m), {thickness:.3f} m thick against {float(b.extent[axis]):.3f} m, "
                            f"within its outline, touching it ({distance:.3f} m)")
        return ""
