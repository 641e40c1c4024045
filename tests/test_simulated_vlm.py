"""The simulated VLM and the ground-truth labels of map points, on a tiny hand-built world.

Each query's ground truth is registered in a real side channel (SimulationTruth) as the instance
image of a frame of its own, and the query's pixels are that whole frame (FramePixels)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from backend.simulated.configs import SimulatedVlmConfig
from backend.simulated.truth import SimulationTruth
from backend.simulated.vlm import COLOR_WORDS, SimulatedBackgroundJudge, SimulatedCaptioner, read_query, showing
from backend.simulated.world_labels import WorldLabeler, label_points
from backend.types import FramePixels, ImageQuery
from shared.sim.world import Appearance, Box, Cylinder, Relation, Room, World, WorldObject

FLOOR, WALL, DESK, VASE, DRAWER, MUG, PLANT = 1, 2, 3, 4, 5, 6, 7
QUIET = dict(modifier_prob=0.0, synonym_prob=0.0, base_error_prob=0.0, recognition_half_px=0.0, fill_exponent=0.0,
             clutter_exponent=0.0, isolation_cost=0.0, context_pull=0.0, centre_sigma=0.6)
"""No confusion: every reading has clarity 1 and names its object's category."""


def _box_object(i, category, synonyms, center, extent, color=(0.5, 0.5, 0.5), structural=False):
    return WorldObject(id=i, category=category, synonyms=list(synonyms), center=list(center), extent=list(extent),
                       yaw=0.0, parts=[Box(list(center), list(extent))], appearance=Appearance(list(color)),
                       structural=structural)


def _world() -> World:
    """Floor (z < 0), the wall y > 2, a desk 1.2 x 0.6 x 0.75 at the origin with a drawer in its front
    face, a red vase (cylinder r = 0.1) in front of it, a mug on it, a plant in a far corner."""
    vase = WorldObject(id=VASE, category="vase", synonyms=["flower vase", "jar"], center=[0.0, -0.6, 0.2],
                       extent=[0.2, 0.2, 0.4], yaw=0.0, parts=[Cylinder([0.0, -0.6, 0.2], 0.1, 0.4)],
                       appearance=Appearance([0.8, 0.12, 0.1]))
    objects = [
        _box_object(FLOOR, "floor", ["ground"], [0, 0, -0.05], [4, 4, 0.1], structural=True),
        _box_object(WALL, "wall", ["partition"], [0, 2.05, 1.5], [4, 0.1, 3], structural=True),
        _box_object(DESK, "desk", ["table", "office desk"], [0, 0, 0.375], [1.2, 0.6, 0.75], color=(0.5, 0.34, 0.2)),
        vase,
        _box_object(DRAWER, "drawer", ["desk drawer"], [0.3, -0.31, 0.55], [0.4, 0.02, 0.15]),
        _box_object(MUG, "mug", ["cup", "coffee mug"], [0.3, 0.1, 0.8], [0.08, 0.08, 0.1], color=(0.9, 0.9, 0.9)),
        _box_object(PLANT, "potted plant", ["plant"], [1.7, 1.7, 0.4], [0.3, 0.3, 0.8], color=(0.2, 0.5, 0.2)),
    ]
    relations = [Relation(DRAWER, "part of", DESK), Relation(MUG, "on", DESK), Relation(VASE, "near", DESK)]
    return World(scene="office", seed=0, room=Room(size=[4.0, 4.0, 3.0]), objects=objects, relations=relations)


TRUTH = SimulationTruth(_world())
"""The side channel every test's VLM reads (one world; each query a frame of its own)."""
_STAMPS = itertools.count(1)


def _query(instance: np.ndarray, rgb=None, mask=None, kind="crop") -> ImageQuery:
    """A query whose pixels are a whole frame with this ground-truth instance image."""
    stamp = next(_STAMPS)
    TRUTH.add_instance(stamp, instance)
    height, width = instance.shape
    # Textured pixels by default: a flat image shows nothing to the simulated VLM.
    rgb = rgb if rgb is not None else np.random.default_rng(stamp).integers(0, 255, (height, width, 3), dtype=np.uint8)
    return ImageQuery(rgb=rgb, source=FramePixels(stamp, (0, 0, width, height)), mask=mask, kind=kind)


def _read(query: ImageQuery, config: SimulatedVlmConfig):
    return read_query(TRUTH.labels_under(query), query, TRUTH.world, config)


def _crop(layout: dict[int, slice], shape=(20, 20), mask_of=None, kind="crop", seed=0, instance=None) -> ImageQuery:
    """An instance patch filled column band by column band: {id: column slice}; rows all set."""
    if instance is None:
        instance = np.zeros(shape, np.uint16)
        for i, cols in layout.items():
            instance[:, cols] = i
    mask = instance == mask_of if mask_of is not None else None
    rgb = np.random.default_rng(seed).integers(0, 255, (*instance.shape, 3), dtype=np.uint8)
    return _query(instance, rgb, mask, kind)


def _varied_queries(n: int, object_id: int, background: int = WALL) -> list[ImageQuery]:
    """n different crops (the object's band shifts and widens) all dominated by object_id."""
    out = []
    for k in range(n):
        shape = (16 + k % 7, 24 + k // 7 % 11)
        instance = np.full(shape, background, np.uint16)
        start = k % 3
        instance[:, start : start + shape[1] * 2 // 3] = object_id
        instance[0, -1] = [FLOOR, WALL][k % 2]
        out.append(_query(instance))
    return out


# -- reading the image -------------------------------------------------------------------------


def test_dominant_instance_is_named_with_no_confusion():
    vlm = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**QUIET))
    assert vlm.caption(_crop({WALL: slice(0, 8), DESK: slice(8, 20)})) == "desk"
    assert vlm.caption(_crop({MUG: slice(0, 11), VASE: slice(11, 20)})) == "mug"
    assert vlm.name == "simulated-vlm"


def test_occluder_filling_the_crop_is_named_and_the_mask_is_not_read():
    """A real VLM is not shown the segment's mask: the desk's crop with a vase in front is a vase."""
    with_mask = _crop({DESK: slice(0, 6), VASE: slice(6, 20)}, mask_of=DESK)
    without = ImageQuery(rgb=with_mask.rgb, source=with_mask.source, kind="crop")
    vlm = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**QUIET))
    assert vlm.caption(with_mask) == vlm.caption(without) == "vase"


def test_the_middle_of_the_picture_decides_between_equal_areas():
    cfg = SimulatedVlmConfig(**QUIET)
    instance = np.full((20, 20), WALL, np.uint16)
    instance[:, 0:8], instance[:, 8:16] = DESK, VASE  # 8 columns each; the vase is nearer the centre
    assert _read(_crop({}, instance=instance), cfg).instance_id == VASE
    assert _read(_crop({}, instance=instance[:, ::-1].copy()), cfg).instance_id == VASE
    # Equal weights: the smaller id.
    assert _read(_crop({DESK: slice(0, 10), VASE: slice(10, 20)}), cfg).instance_id == DESK


def test_objects_beat_the_room_behind_them_only_when_they_cover_enough():
    instance = np.full((20, 20), WALL, np.uint16)
    instance[:, 9:12] = MUG  # a central mug, 15 % of the picture
    wall_and_mug = _crop({}, instance=instance)
    assert SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**QUIET)).caption(wall_and_mug) == "mug"
    strict = SimulatedVlmConfig(**QUIET, foreground_min_fraction=0.35)
    assert SimulatedCaptioner(TRUTH, strict).caption(wall_and_mug) == "wall"
    assert SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**QUIET)).caption(_crop({})) == "nothing"


def test_only_pixels_that_show_something_carry_their_label():
    """A flat fill (one exact colour over at least flat_fill_min_fraction) shows nothing: a black
    image reads as nothing, and a desk painted over in one colour leaves the mug beside it."""
    vlm = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**QUIET))
    crop = _crop({DESK: slice(0, 14), MUG: slice(14, 20)})
    assert vlm.caption(crop) == "desk"
    black = ImageQuery(rgb=np.zeros_like(crop.rgb), source=crop.source, kind="crop")
    assert vlm.caption(black) == "nothing"
    painted = crop.rgb.copy()
    painted[:, 0:14] = (200, 30, 30)
    assert vlm.caption(ImageQuery(rgb=painted, source=crop.source, kind="crop")) == "mug"
    # The same paint over less than the threshold is no fill.
    lenient = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**QUIET, flat_fill_min_fraction=0.9))
    assert lenient.caption(ImageQuery(rgb=painted, source=crop.source, kind="crop")) == "desk"
    np.testing.assert_array_equal(showing(painted, vlm.config)[:, :14], False)


def test_a_crop_and_a_re_shot_with_the_same_pixels_get_the_same_answer(monkeypatch):
    """One reading rule: the image's kind changes nothing, and read_image reads both, with the
    captioner's own config."""
    import backend.simulated.vlm as vlm_module

    noisy = SimulatedVlmConfig(recognition_half_px=200.0, base_error_prob=0.3, synonym_prob=0.5, modifier_prob=0.5)
    vlm = SimulatedCaptioner(TRUTH, noisy)
    seen = []
    real_read_image = vlm_module.read_image
    monkeypatch.setattr(vlm_module, "read_image",
                        lambda labels, rgb, world, config: seen.append(config) or real_read_image(labels, rgb, world, config))
    for query in _varied_queries(40, DRAWER):
        as_reshot = ImageQuery(rgb=query.rgb, source=query.source, kind="reshot")
        assert vlm.caption(query) == vlm.caption(as_reshot)
        assert vlm.caption(query, context="a desk") == vlm.caption(as_reshot, context="a desk")
    assert len(seen) == 160 and all(c is noisy for c in seen)


def test_clarity_follows_size_fill_and_share():
    """Analytic: n showing pixels over n + half; the silhouette's share filled; the object's share of
    the objects in view (a huge centre sigma makes the weights flat)."""
    flat = dict(QUIET, centre_sigma=1e6)
    instance = np.full((20, 20), WALL, np.uint16)
    instance[2:12, 2:12] = DESK  # 100 pixels ...
    instance[5:9, 5:9] = WALL  # ... with a 4 x 4 hole: 84 showing, silhouette 100
    instance[14:18, 14:19] = MUG  # 20 pixels of another object
    cfg = SimulatedVlmConfig(**{**flat, "recognition_half_px": 84.0, "fill_exponent": 1.0, "clutter_exponent": 1.0,
                                "base_error_prob": 0.1, "silhouette_radius_px": 0})
    reading = _read(_crop({}, instance=instance), cfg)
    assert reading.instance_id == DESK and reading.pixels == 84
    assert reading.fill == pytest.approx(0.84) and reading.share == pytest.approx(84 / 104)
    assert reading.clarity == pytest.approx(0.9 * 0.5 * 0.84 * 84 / 104)
    floor_only = _read(_crop({FLOOR: slice(0, 20)}), cfg)
    assert floor_only.share == 1.0 and floor_only.fill == pytest.approx(1.0)


def test_an_object_with_nothing_around_it_is_harder_to_recognise():
    """context = 1 - isolation_cost * (1 - min(1, surroundings / context_full_share)): a desk on a
    blank page (a render's background is a flat fill) loses the whole cost, one with a third of
    the picture around it none, and one with a tenth around it a share."""
    cfg = SimulatedVlmConfig(**{**QUIET, "isolation_cost": 0.4, "context_full_share": 0.3})
    alone = np.zeros((20, 20), np.uint16)
    alone[5:15, 5:15] = DESK
    rgb = np.random.default_rng(3).integers(0, 255, (20, 20, 3), dtype=np.uint8)
    rgb[alone == 0] = 255  # the renderer's white background
    reading = _read(_query(alone, rgb=rgb, kind="reshot"), cfg)
    assert reading.surroundings == 0.0 and reading.clarity == pytest.approx(0.6)
    in_context = np.full((20, 20), WALL, np.uint16)
    in_context[4:16, 3:17] = DESK  # 168 of 400 pixels: 58 % around it
    assert _read(_crop({}, instance=in_context), cfg).clarity == pytest.approx(1.0)
    tenth = np.full((20, 20), WALL, np.uint16)
    tenth[:, 1:19] = DESK  # 10 % around it
    assert _read(_crop({}, instance=tenth), cfg).clarity == pytest.approx(1 - 0.4 * (1 - 0.1 / 0.3))


def test_a_composite_is_answered_from_its_clearer_half():
    cfg = SimulatedVlmConfig(**{**QUIET, "fill_exponent": 2.0})
    instance = np.zeros((20, 40), np.uint16)
    instance[2:18, 2:18] = DESK
    instance[2:18:2, 2:18] = 0  # the left half's desk is every other row: half its silhouette
    instance[2:18, 22:38] = VASE
    composite = _crop({}, kind="composite", instance=instance)
    reading = _read(composite, cfg)
    assert reading.instance_id == VASE and reading.fill == pytest.approx(1.0)
    swapped = _crop({}, kind="composite", instance=np.concatenate([instance[:, 20:], instance[:, :20]], axis=1))
    assert _read(swapped, cfg).instance_id == VASE
    with pytest.raises(ValueError, match="2 pixels wide"):
        _read(_crop({DESK: slice(0, 1)}, shape=(4, 1), kind="composite"), cfg)


def test_reshot_is_read_through_the_labels_of_fused_points():
    """A fused desk that swallowed the vase: its re-shot shows the vase where those points land."""
    world = _world()
    rng = np.random.default_rng(0)
    desk_top = np.column_stack([rng.uniform(-0.55, 0.55, 300), rng.uniform(-0.25, 0.25, 300), np.full(300, 0.75)])
    angle = rng.uniform(0, 2 * np.pi, 100)
    vase_side = np.column_stack([0.1 * np.cos(angle), -0.6 + 0.1 * np.sin(angle), rng.uniform(0.05, 0.35, 100)])
    points = np.vstack([desk_top, vase_side])
    labels = label_points(points, world)
    # An orthographic top-down splat onto a 40 x 40 grid over x, y in [-0.7, 0.7].
    pixel = np.clip(((points[:, :2] + 0.7) / 1.4 * 40).astype(int), 0, 39)
    instance = np.zeros((40, 40), np.uint16)
    instance[pixel[:, 1], pixel[:, 0]] = labels
    reshot = _query(instance, kind="reshot")
    assert SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**QUIET)).caption(reshot) == "desk"
    vase_only = np.where(instance == VASE, instance, 0)
    reshot_vase = _query(vase_only, kind="reshot")
    assert SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**QUIET)).caption(reshot_vase) == "vase"


# -- the confusion model -----------------------------------------------------------------------

MISREAD = dict(QUIET, base_error_prob=1.0, unsure_share=0.0)
"""Every reading is a misreading (clarity 0) and none is an abstention."""


def test_no_confusion_always_gives_the_category():
    vlm = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**QUIET, seed=5))
    assert {vlm.caption(q) for q in _varied_queries(60, MUG)} == {"mug"}
    # A clear reading (clarity 1) is never pulled by a context, whatever it names.
    pulled = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**{**QUIET, "context_pull": 1.0}))
    assert {pulled.caption(q, context="a desk; a potted plant") for q in _varied_queries(30, DRAWER)} == {"drawer"}


def test_synonym_probability_one_gives_only_synonyms():
    vlm = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**{**QUIET, "synonym_prob": 1.0}))
    answers = {vlm.caption(q) for q in _varied_queries(60, MUG)}
    assert answers <= {"cup", "coffee mug"} and len(answers) == 2


def test_modifier_is_the_nearest_colour_or_a_size_word():
    world = _world()
    vlm = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**{**QUIET, "modifier_prob": 1.0}))
    nearest = min(COLOR_WORDS, key=lambda c: np.linalg.norm(np.subtract(c[1], world.object(VASE).appearance.color)))
    assert nearest[0] == "red"
    # The vase (0.4 m) is neither small nor large: only its colour; the 0.1 m mug may be "small".
    assert {vlm.caption(q) for q in _varied_queries(40, VASE)} == {"red vase"}
    assert {vlm.caption(q) for q in _varied_queries(60, MUG)} == {"white mug", "small mug"}


def test_part_whole_slips_follow_the_worlds_part_of_relations():
    vlm = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**{**MISREAD, "part_whole_share": 1.0}))
    assert {vlm.caption(q) for q in _varied_queries(30, DRAWER)} == {"desk"}  # the whole for a part
    assert {vlm.caption(q) for q in _varied_queries(30, DESK)} == {"drawer"}  # a part for the whole
    assert "mug" not in {vlm.caption(q) for q in _varied_queries(30, MUG)}  # "on" is no part-whole relation


def test_misreadings_name_other_categories_of_the_world_or_abstain():
    world = _world()
    vlm = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**{**MISREAD, "part_whole_share": 0.0}))
    answers = [vlm.caption(q) for q in _varied_queries(80, MUG)]
    assert "mug" not in answers and set(answers) <= set(world.categories()) - {"mug"}
    assert len(set(answers)) >= 3
    unsure = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**{**MISREAD, "unsure_share": 1.0}))
    assert {unsure.caption(q) for q in _varied_queries(20, MUG)} == {"unidentified object"}


def test_error_rate_matches_its_probability():
    vlm = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**{**QUIET, "base_error_prob": 0.4, "unsure_share": 0.5}))
    answers = [vlm.caption(q) for q in _varied_queries(400, MUG)]
    assert np.mean([a != "mug" for a in answers]) == pytest.approx(0.4, abs=0.07)
    assert np.mean([a == "unidentified object" for a in answers]) == pytest.approx(0.2, abs=0.06)


def test_a_context_pulls_unclear_readings_towards_what_it_names_right_or_wrong():
    """context_pull * (1 - clarity) of the answers name a category the context mentions: a context
    naming the object lowers the error rate, one naming something else raises it."""
    cfg = SimulatedVlmConfig(**{**QUIET, "base_error_prob": 0.5, "unsure_share": 0.0, "context_pull": 0.8})
    vlm = SimulatedCaptioner(TRUTH, cfg)
    queries = _varied_queries(300, MUG)
    alone = np.mean([vlm.caption(q) != "mug" for q in queries])
    right = np.mean([vlm.caption(q, context="a coffee mug") != "mug" for q in queries])
    wrong = [vlm.caption(q, context="a potted plant") for q in queries]
    assert alone == pytest.approx(0.5, abs=0.08)
    assert right == pytest.approx(0.5 * (1 - 0.4), abs=0.08)  # the pull (0.4) always lands on the mug
    assert np.mean([a == "potted plant" for a in wrong]) == pytest.approx(0.4 + 0.6 * 0.5 / 5, abs=0.08)
    assert np.mean([a != "mug" for a in wrong]) > alone


def test_same_query_same_answer_and_seeds_matter():
    noisy = dict(modifier_prob=0.5, synonym_prob=0.5, base_error_prob=0.4)
    queries = _varied_queries(40, DRAWER)
    first = [SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**noisy, seed=1)).caption(q) for q in queries]
    again = [SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**noisy, seed=1)).caption(q) for q in reversed(queries)]
    assert first == again[::-1]
    other_seed = [SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**noisy, seed=2)).caption(q) for q in queries]
    assert other_seed != first
    vlm = SimulatedCaptioner(TRUTH, SimulatedVlmConfig(**noisy, seed=1))
    with_context = [vlm.caption(q, context="a mug nearby") for q in queries]
    assert with_context != first  # the context is part of the query


def test_real_data_is_refused():
    real = ImageQuery(rgb=np.zeros((8, 8, 3), np.uint8), mask=np.ones((8, 8), bool))
    with pytest.raises(ValueError, match="only on captures of the synthetic world"):
        SimulatedCaptioner(TRUTH).caption(real)
    with pytest.raises(ValueError, match="only on captures of the synthetic world"):
        SimulatedBackgroundJudge(TRUTH).is_background(real, "a wall")
    stranger = _crop({DESK: slice(0, 10), 99: slice(10, 20)})
    with pytest.raises(ValueError, match=r"\[99\]"):
        SimulatedCaptioner(TRUTH).caption(stranger)


def test_background_judge_reads_the_dominant_instance():
    judge = SimulatedBackgroundJudge(TRUTH)
    assert judge.is_background(_crop({WALL: slice(0, 19), MUG: slice(19, 20)}), "a mug")  # 5 % mug: the wall
    assert judge.is_background(_crop({FLOOR: slice(0, 20)}), "a desk")
    assert not judge.is_background(_crop({WALL: slice(0, 10), DESK: slice(10, 20)}), "a wall")
    assert not judge.is_background(_crop({}), "nothing")


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="synonym_prob"):
        SimulatedVlmConfig(synonym_prob=1.5)
    with pytest.raises(ValueError, match="recognition_half_px"):
        SimulatedVlmConfig(recognition_half_px=-1.0)
    with pytest.raises(ValueError, match="centre_sigma"):
        SimulatedVlmConfig(centre_sigma=0.0)


# -- labels of map points ----------------------------------------------------------------------


def test_label_points_on_known_surfaces_and_far_away():
    world = _world()
    labeler = WorldLabeler(world)
    rng = np.random.default_rng(3)
    # The desk's top face away from the mug, 1 cm above it; the plant's side face x = 1.55.
    top = np.column_stack([rng.uniform(-0.55, 0.0, 50), rng.uniform(-0.25, 0.25, 50), np.full(50, 0.76)])
    plant_side = np.column_stack([np.full(20, 1.55), rng.uniform(1.6, 1.8, 20), rng.uniform(0.1, 0.7, 20)])
    np.testing.assert_array_equal(labeler.label(top), DESK)
    np.testing.assert_array_equal(labeler.label(plant_side), PLANT)
    # The vase's curved side (the renderer's 48-gon inscribed in r = 0.1).
    angle = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    vase = np.column_stack([0.1 * np.cos(angle), -0.6 + 0.1 * np.sin(angle), np.full(24, 0.2)])
    np.testing.assert_array_equal(labeler.label(vase), VASE)
    # 1 m above the desk and 0.8 m from the wall: nothing within 5 cm, the desk within 2 m.
    far = np.array([[-0.4, 0.0, 1.75], [-1.0, 1.2, 2.0]])
    np.testing.assert_array_equal(labeler.label(far), 0)
    ids, distance = labeler.nearest(far)
    np.testing.assert_allclose(distance, [1.0, 0.8], atol=1e-5)
    assert list(ids) == [DESK, WALL]
    np.testing.assert_array_equal(label_points(np.array([[-0.4, 0.0, 1.75]]), world, max_distance_m=1.1), [DESK])
    # The floor and the wall are structural objects with ids of their own.
    np.testing.assert_array_equal(labeler.label(np.array([[-1.5, -1.5, 0.0], [-1.5, 2.0, 1.0]])), [FLOOR, WALL])
    assert labeler.label(np.zeros((0, 3))).shape == (0,)


def test_label_points_rejects_bad_input():
    labeler = WorldLabeler(_world())
    with pytest.raises(ValueError, match="N x 3"):
        labeler.label(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        labeler.label(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match="max_distance_m"):
        labeler.label(np.zeros((1, 3)), max_distance_m=0.0)


def test_a_drifted_copy_of_an_object_is_labelled_as_that_object():
    """Map points sit where the drifting odometry put them: the vase's side seen 12 cm off along y
    (toward the desk) lies on no surface or on the desk; aligned to the vase first, it is the vase."""
    labeler = WorldLabeler(_world())
    angle = np.linspace(0, 2 * np.pi, 96, endpoint=False)
    heights = np.linspace(0.05, 0.35, 8)
    side = np.array([[0.1 * np.cos(a), -0.6 + 0.1 * np.sin(a), z] for a in angle for z in heights]
                    + [[r * np.cos(a), -0.6 + r * np.sin(a), 0.4] for a in angle for r in (0.03, 0.06)])  # and its top
    drift = np.array([0.03, 0.12, -0.02])
    drifted = side + drift
    assert np.mean(labeler.label(drifted) == VASE) < 0.5  # labelled where they lie: mostly not the vase
    np.testing.assert_allclose(labeler.drift_offset(drifted, VASE), -drift, atol=0.01)
    assert np.mean(labeler.label_object(drifted, VASE) == VASE) > 0.95
    # Without a ground-truth instance the points are labelled where they lie; the offset is bounded.
    np.testing.assert_array_equal(labeler.label_object(drifted, None), labeler.label(drifted))
    assert np.linalg.norm(labeler.drift_offset(side + [0.0, 0.0, 2.0], VASE, max_drift_m=0.3)) <= 0.3 + 1e-9
    with pytest.raises(ValueError, match="not an object"):
        labeler.drift_offset(side, 999)


# -- issue 16's negative control ----------------------------------------------------------------


def test_a_black_re_shot_is_not_read_as_the_object():
    from backend.mapping.objects import MapObject
    from backend.semantics.reshot import reshoot

    rng = np.random.default_rng(1)
    desk_top = np.column_stack([rng.uniform(-0.55, 0.55, 400), rng.uniform(-0.25, 0.25, 400), np.full(400, 0.75)])
    colors = np.full((len(desk_top), 3), 0.5, np.float32)
    desk = MapObject(id=70, points=desk_top, colors=colors, embedding=np.ones(4) / 2)
    truth = SimulationTruth(_world())
    truth.objects_mapped([desk])
    query = reshoot(desk.points, desk.colors, None).best.to_image_query(desk.id)
    black = ImageQuery(rgb=np.zeros_like(query.rgb), source=query.source, mask=query.mask, kind="reshot")
    vlm = SimulatedCaptioner(truth, SimulatedVlmConfig(**QUIET))
    assert vlm.caption(query) == "desk"
    assert vlm.caption(black) != "desk"  # a VLM shown a black image cannot name the desk
