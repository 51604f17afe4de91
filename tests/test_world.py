"""The PyBullet world: geometry, driven robots, ball physics, several worlds in one process."""
import math

import pytest

from robot.field import BLUE_GOAL, YELLOW_GOAL, FieldSpec, Pose2D, WorldLayout
from robot.kinematics import Twist
from sim_backend.world import World

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def world():
    w = World(layout=WorldLayout(observer=Pose2D(-1.0, 0.0, 0.0), performer=Pose2D(1.5, 1.0, math.pi),
                                 ball=(0.0, 0.0)))
    yield w
    w.close()


def test_reset_places_everything_and_zeroes_time(world):
    world.set_robot_twist("observer", Twist(0.5, 0.0, 0.0))
    world.step(100)
    layout = WorldLayout(observer=Pose2D(0.3, -0.4, 1.0), performer=Pose2D(-2.0, 1.0, -0.5), ball=(1.0, 0.5),
                         teammate1=(-0.5, 1.5), teammate2=(-0.5, -1.5))
    world.reset(layout)
    assert world.time == 0.0
    o = world.robot_pose("observer")
    assert (o.x, o.y, o.heading) == pytest.approx((0.3, -0.4, 1.0), abs=1e-9)
    assert world.ball_position() == pytest.approx((1.0, 0.5), abs=1e-9)
    assert world.teammate_position("teammate2") == pytest.approx((-0.5, -1.5))
    world.step(240)  # the held twist was zeroed by reset: nothing drives
    o2 = world.robot_pose("observer")
    assert (o2.x, o2.y) == pytest.approx((0.3, -0.4), abs=1e-6)
    assert world.time == pytest.approx(1.0)


def test_twist_is_robot_frame_and_integrates_exactly(world):
    world.set_robot_pose("observer", Pose2D(0.0, -1.0, math.pi / 2))  # facing +y
    world.set_ball(2.0, 1.5)
    world.set_robot_twist("observer", Twist(0.4, 0.1, 0.0))  # forward and to its left
    world.step(480)  # 2 s
    p = world.robot_pose("observer")
    # Facing +y: forward is +y, left is -x.
    assert p.x == pytest.approx(-0.2, abs=2e-3)
    assert p.y == pytest.approx(-1.0 + 0.8, abs=2e-3)
    assert p.heading == pytest.approx(math.pi / 2, abs=1e-4)
    world.set_robot_twist("observer", Twist(0.0, 0.0, 1.0))
    world.step(240)
    assert world.robot_pose("observer").heading == pytest.approx(math.pi / 2 + 1.0, abs=2e-3)


def test_robot_pushes_the_ball_and_the_ball_rolls_to_a_stop(world):
    world.set_robot_twist("observer", Twist(0.8, 0.0, 0.0))
    world.step(240 * 2)
    bx, by = world.ball_position()
    assert bx > 0.5  # pushed along +x by real contacts
    assert abs(by) < 0.1
    world.set_robot_twist("observer", Twist())
    world.step(240 * 12)
    vx, vy = world.ball_velocity()
    assert math.hypot(vx, vy) < 0.01  # rolling friction stopped it
    assert world.ball_position()[0] < 2.9  # and not by the goal


def test_robot_stays_upright_and_inside_the_walls(world):
    world.set_robot_pose("observer", Pose2D(0.0, 1.2, math.pi / 2))
    world.set_ball(-2.0, -1.0)
    world.set_robot_twist("observer", Twist(1.0, 0.0, 0.3))  # into the side wall at y = +2
    world.step(240 * 3)
    p = world.robot_pose("observer")
    assert p.y < 2.0 - 0.15  # the wall held it (radius 0.2, small penetration)
    snap = world.snapshot()
    assert snap.robots["observer"].y == pytest.approx(p.y)


def test_ball_in_goal_names_the_goal(world):
    assert world.ball_in_goal() is None
    world.set_ball(2.5, 0.1, 3.0, 0.0)
    world.step(240 * 2)
    assert world.ball_in_goal() == YELLOW_GOAL
    world.set_ball(-2.5, -0.2, -3.0, 0.0)
    world.step(240 * 2)
    assert world.ball_in_goal() == BLUE_GOAL
    world.set_ball(2.5, 1.5, 3.0, 0.0)  # beside the mouth: the wall sends it back
    world.step(240 * 2)
    assert world.ball_in_goal() is None


def test_two_worlds_in_one_process_are_independent():
    with World() as a, World() as b:
        assert a.client_id != b.client_id
        a.set_robot_twist("performer", Twist(0.5, 0.0, 0.0))
        pa0, pb0 = a.robot_pose("performer"), b.robot_pose("performer")
        a.step(240)
        b.step(240)
        pa, pb = a.robot_pose("performer"), b.robot_pose("performer")
        assert math.hypot(pa.x - pa0.x, pa.y - pa0.y) == pytest.approx(0.5, abs=0.01)
        assert (pb.x, pb.y) == pytest.approx((pb0.x, pb0.y), abs=1e-6)


def test_bad_input_is_a_typed_error_and_moves_nothing(world):
    with pytest.raises(ValueError):
        world.set_robot_twist("observer", Twist(float("nan"), 0.0, 0.0))
    with pytest.raises(KeyError):
        world.set_robot_twist("nobody", Twist())
    with pytest.raises(ValueError):
        World(time_step=0.0)
    with pytest.raises(ValueError):
        World(robots=("no-such-colour",))
    p0 = world.robot_pose("observer")
    world.step(60)
    p1 = world.robot_pose("observer")
    assert (p1.x, p1.y, p1.heading) == pytest.approx((p0.x, p0.y, p0.heading), abs=1e-6)


def test_closed_world_refuses_calls():
    w = World()
    w.close()
    w.close()  # idempotent
    with pytest.raises(RuntimeError):
        w.step()


def test_snapshot_is_plain_data_of_every_pose(world):
    s = world.snapshot()
    assert set(s.robots) == {"performer", "observer"}
    assert set(s.teammates) == {"teammate1", "teammate2"}
    assert s.ball == pytest.approx((0.0, 0.0), abs=1e-6)
    assert s.ball_z == pytest.approx(FieldSpec().ball_radius, abs=1e-3)
    assert s.field == world.field
