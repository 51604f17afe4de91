"""robot.wire's fast encoder (orjson): the same JSON values as the stdlib path, NaN still refused,
and every case orjson would get wrong goes to the stdlib path."""
import json
import math

import pytest
from hypothesis import given, settings, strategies as st

from robot import wire
from robot.observation import Track, TrackFrame, TrackStatus, Visibility
from test_wire import samples

pytestmark = pytest.mark.timeout(20)


def stdlib_encode(msg) -> bytes:
    """The stdlib path alone: what encode() gave before the fast path."""
    return json.dumps(wire.to_dict(msg), allow_nan=False, separators=(",", ":")).encode("utf-8")


def test_orjson_is_installed_so_the_fast_path_runs():
    assert wire._orjson is not None  # a dependency in pyproject.toml


@pytest.mark.parametrize("name", wire.SCHEMA_NAMES)
def test_every_schema_encodes_to_the_stdlib_json_values(name):
    msg = samples()[name]
    fast, slow = wire.encode(msg), stdlib_encode(msg)
    assert json.loads(fast) == json.loads(slow)
    assert wire.decode(name, fast) == msg


def test_perception_messages_take_the_fast_path():
    # tracks and detections carry no null and ASCII text only: orjson's bytes are sent
    for name in ("tracks", "detections"):
        obj = wire.to_dict(samples()[name])
        assert wire._fast_dumps(obj) is not None
        assert wire.encode(samples()[name]) == wire._fast_dumps(obj)


def _tracks(u: float, name: str = "ball") -> wire.TracksMessage:
    t = Track(1, name, TrackStatus.CONFIRMED, u, 10.0, 12.0, 5.0, 5.0)
    return wire.TracksMessage(TrackFrame(100.0, 1, 320, 240, (t,)), "observer", 100.5)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_numbers_are_still_refused(bad):
    # orjson alone would write null here
    with pytest.raises(wire.WireError) as exc:
        wire.encode(_tracks(bad))
    assert exc.value.reason == "non_finite"


def test_null_non_ascii_and_huge_integers_use_the_stdlib_path():
    none_field = samples()["intention"]  # V None, intention None
    assert wire._fast_dumps(wire.to_dict(none_field)) is None
    assert wire.encode(none_field) == stdlib_encode(none_field)
    accented = _tracks(3.0, name="balle_é")
    assert wire._fast_dumps(wire.to_dict(accented)) is None
    assert wire.encode(accented) == stdlib_encode(accented)  # \u00e9 escaped, as before
    huge = wire.HealthMessage({"c": wire.ComponentHealth(counters={"n": 2 ** 70})}, 1.0, "observer", 1.0)
    assert wire._fast_dumps(wire.to_dict(huge)) is None
    assert wire.encode(huge) == stdlib_encode(huge)


def test_without_orjson_encode_is_the_stdlib_path(monkeypatch):
    monkeypatch.setattr(wire, "_orjson", None)
    for msg in samples().values():
        assert wire.encode(msg) == stdlib_encode(msg)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=12),
       st.sampled_from(list(TrackStatus)), st.sampled_from(list(Visibility)))
def test_random_tracks_give_the_same_json_values(values, status, visibility):
    tracks = tuple(Track(i, "performer", status, v, -v, v / 3, 1.0, 2.0, v, 0.5, abs(v), 0.0, 0.0, visibility)
                   for i, v in enumerate(values))
    msg = wire.TracksMessage(TrackFrame(1.5, 2, 320, 240, tracks), "observer", 2.0)
    fast = wire.encode(msg)
    assert json.loads(fast) == json.loads(stdlib_encode(msg))
    assert wire.decode("tracks", fast) == msg
