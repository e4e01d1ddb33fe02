import numpy as np
import pytest

from gp3jax.perception import sensing
from gp3jax.types import SceneSpec, ShelfSpec
from gp3jax.world import geometry, oracle, scenes

SEEDS = range(12)


@pytest.fixture(scope="module")
def sampled():
    return {sc: [scenes.sample(sc, s) for s in SEEDS] for sc in scenes.SCENARIOS}


def test_counts_and_kinds_per_scenario(sampled):
    for sc, specs in sampled.items():
        for spec in specs:
            kinds = [o.kind for o in spec.objects]
            assert len(kinds) == 12
            assert kinds.count("large") == (1 if sc == 3 else 0)
            assert (kinds.count("rect") > 0) == (sc >= 2)
            assert set(kinds) <= {"cylinder", "square", "rect", "large"}
            assert spec.objects[spec.target].kind in ("cylinder", "square")


def test_graspability_of_kinds(sampled):
    """Cylinders and squares fit the opening from any direction, rects only across the short side, large never."""
    g = geometry.ROBOTIQ_2F85
    limit = g.opening - g.grip_margin
    dirs = np.stack([np.cos(np.linspace(0, np.pi, 37)), np.sin(np.linspace(0, np.pi, 37))], -1)
    for spec in sampled[3]:
        for o in spec.objects:
            w = geometry.grip_width(np.broadcast_to(geometry.footprint(o, spec.sides), (37, spec.sides if o.round else 4, 2)), dirs)
            if o.kind in ("cylinder", "square"):
                assert (w <= limit).all()
            elif o.kind == "rect":
                assert (w <= limit).any() and not (w <= limit).all()
            else:
                assert not (w <= limit).any()


def test_no_overlap_and_inside_shelf(sampled):
    for specs in sampled.values():
        for spec in specs:
            polys = geometry.footprints(spec.objects, spec.sides)
            w, d = spec.shelf.width / 2, spec.shelf.depth
            assert polys[..., 0].min() >= -w and polys[..., 0].max() <= w
            assert polys[..., 1].min() >= 0 and polys[..., 1].max() <= d
            sep = geometry.separation(polys[:, None], polys[None])
            off = ~np.eye(len(polys), dtype=bool)
            assert (sep[off] > 0.009).all()


def test_target_visible_and_not_graspable(sampled):
    """Independent of the sampler's own 2-D check: ray-cast pixels of the target in the front view."""
    total = ok = 0
    for specs in sampled.values():
        for spec in specs:
            obs = sensing.observe(spec, sensing.Viewpoints((0.0,)), width=64, height=64)
            visible = (obs.ids[0] == spec.target).sum() >= 5
            table = oracle.pair_table(spec)
            blocked = not oracle.prehensile_views(table, np.ones(spec.num_objects, bool))[spec.target].any()
            total += 1
            ok += bool(visible and blocked)
    assert ok / total >= 0.95


def test_same_seed_same_scene_and_json_round_trip():
    a, b = scenes.sample(3, 7), scenes.sample(3, 7)
    assert a == b
    assert scenes.sample(3, 8) != a
    assert SceneSpec.from_json(a.to_json()) == a


def test_real_setting_overrides():
    spec = scenes.real_setting(2, 3)
    assert spec.num_objects == 8
    assert (spec.shelf.width, spec.shelf.depth) == (0.40, 0.28)
    polys = geometry.footprints(spec.objects, spec.sides)
    assert polys[..., 0].max() <= 0.20 and polys[..., 1].max() <= 0.28
    custom = scenes.sample(1, 0, kinds=["cylinder"] * 6, shelf=ShelfSpec(width=0.5, depth=0.3))
    assert [o.kind for o in custom.objects] == ["cylinder"] * 6


@pytest.mark.parametrize(
    "scenario, overrides, match",
    [
        (5, {}, "unknown scenario"),
        ("1", {}, "unknown scenario"),
        (1, {"num_objects": 40}, "more than fits"),
        (1, {"num_objects": 1}, "at least 2 objects"),
        (1, {"colour": "red"}, "unknown scene overrides"),
        (1, {"kinds": ["cylinder", "banana"]}, "unknown object kinds"),
        (1, {"kinds": ["large", "rect"]}, "cylinder or square"),
        (1, {"width": -0.2}, "must be positive"),
        (3, {"num_objects": 3}, "at least"),
    ],
)
def test_bad_input(scenario, overrides, match):
    with pytest.raises(ValueError, match=match):
        scenes.sample(scenario, 0, **overrides)


@pytest.mark.parametrize("seed", [-1, 2.5])
def test_a_bad_seed_is_named(seed):
    with pytest.raises(ValueError, match=f"non-negative integer, got {seed}"):
        scenes.sample(2, seed)


def test_narrowest_width_is_the_least_width_over_all_directions():
    from gp3jax.types import ObjectSpec
    from gp3jax.world.geometry import footprint, grip_width, narrowest_width

    objs = [ObjectSpec("rect", 0.1, 0.2, 0.7, (0.05, 0.09), 0.1),
            ObjectSpec("cylinder", 0.0, 0.2, 0.3, (0.03, 0.03), 0.1, round=True)]
    polys = np.stack([footprint(o, 20, pad_to=20) for o in objs])
    ang = np.linspace(0, np.pi, 3601)
    dirs = np.stack([np.cos(ang), np.sin(ang)], -1)
    brute = np.array([grip_width(np.broadcast_to(p, (len(ang),) + p.shape), dirs).min() for p in polys])
    got = narrowest_width(polys)
    np.testing.assert_allclose(got, [0.05, 0.06 * np.cos(np.pi / 20)], atol=1e-9)
    assert np.all(got <= brute + 1e-12) and np.all(brute - got < 2e-5)  # sampled every 0.05 degrees
