"""The baseline's coordinate transformation on RENDERED frames: a ball partly hidden behind the
performer (the usual sight while the performer pushes it away from the observer) is still put
at the performer's feet, not metres beyond it (real World, real renderer, real detector and
tracker; the test alone knows the true positions)."""
import math

import numpy as np
import pytest

from inference.artifact import load_artifact
from inference.baseline import CoordinateTransformEstimator, ball_floor_position, floor_position
from inference.modules import quantise
from inference.view import view_from_detections
from perception.pipeline import Perception
from robot.config import load_config
from robot.field import FieldSpec, Pose2D, WorldLayout
from sim_backend.geometric_camera import measure
from sim_backend.sim_camera import RenderedCamera
from sim_backend.world import World

CFG = load_config()
INTR, MOUNT = CFG.intrinsics(), CFG.mount()
FIELD = FieldSpec()


def _tracks(layout: WorldLayout, frames: int = 6):
    """The observer's confirmed tracks after ``frames`` rendered frames of a still scene, and the
    world's true state."""
    world = World(layout=layout)
    cam = RenderedCamera(world, "observer", INTR, MOUNT)
    perception = Perception(CFG.perception.colors, INTR, noise_px=0.0, drop_rate=0.0,
                            rng=np.random.default_rng(0))
    try:
        for _ in range(frames):
            _, tracks = perception.process(cam.capture())
            world.step(1)
        return tracks, world.snapshot()
    finally:
        cam.close()
        world.close()


def _one(tracks, name):
    (t,) = [t for t in tracks.tracks if t.name == name]
    return t


def _beyond(p, r):
    """A floor point pushed ``r`` m further along the viewing ray (robot frame, m)."""
    d = math.hypot(*p)
    return (p[0] * (d + r) / d, p[1] * (d + r) / d)


@pytest.mark.rendered
@pytest.mark.timeout(15)
def test_hidden_ball_stays_at_the_performers_feet():
    """Fails with the earlier baseline (lowest visible row as the ball's contact point): the
    ball's estimated row in the performer's view was 122 px (bin 3), the truth 239 px (bin 5)."""
    # Observer at the origin facing +x; the performer 1.2 m ahead facing away, its ball touching
    # its front: from the observer the ball's lower part is behind the performer's body.
    perf_x = 1.2
    ball_x = perf_x + FIELD.robot_radius + FIELD.ball_radius + 0.01
    layout = WorldLayout(observer=Pose2D(0.0, 0.0, 0.0), performer=Pose2D(perf_x, 0.0, 0.0), ball=(ball_x, 0.0),
                         teammate1=(-1.5, 1.5), teammate2=(-1.5, -1.5))
    tracks, state = _tracks(layout)
    ball, perf = _one(tracks, "ball"), _one(tracks, "performer")
    assert ball.height < 0.8 * ball.width, "the scene must hide the ball's lower part"
    true_ball = (state.ball[0], state.ball[1])  # observer at the origin, heading 0: robot frame = field frame

    # Its lowest visible row is near the ball's top: the flat floor throws it far away ...
    naive = _beyond(floor_position(ball, MOUNT, INTR), FIELD.ball_radius)
    assert math.dist(naive, true_ball) > 0.4
    # ... the baseline's ball point (its disc centre on the plane of the ball's centre) does not.
    est = ball_floor_position(ball, MOUNT, INTR, FIELD.ball_radius)
    assert math.dist(est, true_ball) < 0.12

    # Through the whole estimator: the ball's row in the performer's view is in the true y bin
    # (the performer, facing its ball, sees it at its feet).
    modules = load_artifact()
    y_edges = next(v.edges for s in modules.specs for v in s.variables if v.kind == "y")
    estimator = CoordinateTransformEstimator(MOUNT, INTR, FIELD)
    view = estimator.estimate(tracks, perf)
    true_view = view_from_detections(measure(state, "performer", MOUNT, INTR), INTR, None)
    assert true_view.get("ball").in_view and view.get("ball").in_view
    assert quantise(view.get("ball").y, y_edges) == quantise(true_view.get("ball").y, y_edges)


@pytest.mark.rendered
@pytest.mark.timeout(15)
def test_unhidden_ball_keeps_its_contact_row():
    # The ball well to the side of the performer: round in the image, its lowest row is used.
    layout = WorldLayout(observer=Pose2D(0.0, 0.0, 0.0), performer=Pose2D(1.4, 0.6, 0.0), ball=(1.3, -0.5),
                         teammate1=(-1.5, 1.5), teammate2=(-1.5, -1.5))
    tracks, state = _tracks(layout)
    ball = _one(tracks, "ball")
    assert ball.height >= 0.9 * ball.width
    est = ball_floor_position(ball, MOUNT, INTR, FIELD.ball_radius)
    plain = _beyond(floor_position(ball, MOUNT, INTR), FIELD.ball_radius)
    assert est == pytest.approx(plain)
    # The flat-floor point of a sphere's lowest visible row lies a little short of its contact
    # point (the tangent ray): about 0.13 m of bias here, the method's own, kept.
    assert math.dist(est, state.ball) < 0.2
