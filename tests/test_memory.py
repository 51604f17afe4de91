"""The observer's memory of objects out of view (inference/memory.py): geometry properties and
the life of an entry."""
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from inference.memory import (ZERO, Displacement, EgoMotion, ObjectMemory, compose, displacement, inverse,
                              move_point)

coord = st.floats(-10.0, 10.0, allow_nan=False)
angle = st.floats(-3.0, 3.0, allow_nan=False)
speed = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(coord, coord, angle)
def test_turning_by_a_then_minus_a_returns_a_point_to_where_it_was(x, y, a):
    p = move_point(move_point((x, y), Displacement(0.0, 0.0, a)), Displacement(0.0, 0.0, -a))
    assert p == pytest.approx((x, y), abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(coord, coord, coord, coord, angle)
def test_a_displacement_then_its_inverse_returns_a_point(x, y, dx, dy, a):
    d = Displacement(dx, dy, a)
    assert move_point(move_point((x, y), d), inverse(d)) == pytest.approx((x, y), abs=1e-7)


@settings(max_examples=200, deadline=None)
@given(coord, coord, st.tuples(coord, coord, angle), st.tuples(coord, coord, angle))
def test_two_moves_are_their_composition(x, y, a, b):
    da, db = Displacement(*a), Displacement(*b)
    assert move_point(move_point((x, y), da), db) == pytest.approx(move_point((x, y), compose(da, db)), abs=1e-7)


@settings(max_examples=200, deadline=None)
@given(coord, coord, speed, speed, angle, st.integers(1, 40))
def test_distance_is_kept_by_a_pure_turn_and_small_steps_add_up_to_the_arc(x, y, vx, vy, wz, n):
    """Turning on the spot keeps every distance; the arc of a constant twist over dt equals the
    same twist integrated in n small steps."""
    turned = move_point((x, y), displacement(EgoMotion(0.0, 0.0, wz), 0.5))
    assert math.hypot(*turned) == pytest.approx(math.hypot(x, y), abs=1e-9)
    one = move_point((x, y), displacement(EgoMotion(vx, vy, wz), 1.0))
    p = (x, y)
    for _ in range(n):
        p = move_point(p, displacement(EgoMotion(vx, vy, wz), 1.0 / n))
    assert p == pytest.approx(one, abs=1e-6)


def test_driving_forward_brings_a_point_ahead_nearer():
    assert move_point((2.0, 0.0), displacement(EgoMotion(0.5, 0.0, 0.0), 1.0)) == pytest.approx((1.5, 0.0))
    # Turning left puts a point that was ahead to the right (negative y).
    assert move_point((2.0, 0.0), displacement(EgoMotion(0.0, 0.0, 1.0), 0.2))[1] < 0.0


def test_bad_motion_is_no_motion():
    assert displacement(None, 0.1) is ZERO
    assert displacement(EgoMotion(float("nan"), 0.0, 0.0), 0.1) is ZERO
    assert displacement(EgoMotion(1.0, 0.0, 0.0), -0.1) is ZERO
    assert displacement(object(), 0.1) is ZERO


def test_an_entry_ages_grows_uncertain_and_is_forgotten():
    m = ObjectMemory(memory_s=2.0, sigma0=0.1, growth={"ball": 0.5}, default_growth=0.02)
    m.observe("ball", 1.0, 0.0)
    m.observe("blue_goal", 3.0, 1.0)
    assert m.get("ball").seen and m.get("ball").age == 0.0
    m.advance(displacement(EgoMotion(0.0, 0.0, 0.5), 1.0), 1.0)
    b, g = m.get("ball"), m.get("blue_goal")
    assert not b.seen and b.age == pytest.approx(1.0)
    assert b.sigma == pytest.approx(0.6) and g.sigma == pytest.approx(0.12)
    assert b.bearing == pytest.approx(-0.5)  # the observer turned left by 0.5 rad
    m.advance(ZERO, 1.5)
    assert m.get("ball") is None and m.get("blue_goal") is None
    with pytest.raises(ValueError):
        ObjectMemory(memory_s=float("inf"))


def test_landmarks_outlive_the_moving_objects_in_memory():
    """A name with its own lifetime (the goals and teammates, which stand still) is kept that
    long; the rest are forgotten after memory_s. Bad lifetimes are refused."""
    mem = ObjectMemory(10.0, lifetimes={"blue_goal": 30.0})
    mem.observe("blue_goal", 3.0, 0.0)
    mem.observe("ball", 1.0, 0.0)
    for _ in range(15):
        mem.advance(ZERO, 1.0)
    assert mem.get("ball") is None and mem.get("blue_goal") is not None
    for _ in range(16):
        mem.advance(ZERO, 1.0)
    assert mem.get("blue_goal") is None
    with pytest.raises(ValueError):
        ObjectMemory(10.0, lifetimes={"blue_goal": float("nan")})


def test_the_engine_remembers_goals_and_teammates_longer_than_the_ball():
    from inference.artifact import load_artifact
    from inference.intention import LANDMARKS, IntentionEngine

    modules = load_artifact()

    eng = IntentionEngine(modules, memory_s=10.0, landmark_memory_s=30.0)
    assert all(eng.memory.lifetimes[n] == 30.0 for n in LANDMARKS) and "ball" not in eng.memory.lifetimes
    assert IntentionEngine(modules, memory_s=40.0, landmark_memory_s=30.0).memory.lifetimes["blue_goal"] == 40.0
    with pytest.raises(ValueError):
        IntentionEngine(modules, landmark_memory_s=-1.0)
