"""Parts that sleep until touched: frozen while untouched, woken by a moving body's contact."""
import numpy as np
import pytest

from cell.sleeping import WAKE_SPEED_M_S, SleepingParts, at_rest, contact_bodies, resting_on_something


def box(world, half_m, pos_m, mass_kg=0.2):
    p = world.p
    return p.createMultiBody(mass_kg, p.createCollisionShape(p.GEOM_BOX, halfExtents=[half_m] * 3), basePosition=pos_m)


def settled(world, bodies, steps=240):
    world.step(steps)
    assert all(at_rest(world, b) for b in bodies)
    return bodies


def test_contact_bodies_lists_what_touches_a_body_from_one_query(world):
    p = world.p
    floor = p.createMultiBody(0, p.createCollisionShape(p.GEOM_BOX, halfExtents=[1, 1, 0.1]), basePosition=[0, 0, -0.1])
    a, b = box(world, 0.02, [0, 0, 0.02]), box(world, 0.02, [0.3, 0, 0.02])
    settled(world, [a, b])
    assert contact_bodies(world, floor) == {a, b}
    assert contact_bodies(world, a) == {floor} == contact_bodies(world, b)


def test_only_parts_at_rest_on_something_may_sleep(floor_world):
    w = floor_world
    resting = settled(w, [box(w, 0.02, [0, 0, 0.02])])[0]
    in_mid_air = box(w, 0.02, [0.3, 0, 0.5], mass_kg=0.0)  # held still, touching nothing
    w.p.changeDynamics(in_mid_air, -1, mass=0.2)
    sliding = box(w, 0.02, [-0.3, 0, 0.02])
    w.step(10)
    w.p.resetBaseVelocity(sliding, [0.2, 0, 0])
    assert resting_on_something(w, [resting, in_mid_air, sliding]) == [resting]


def test_a_sleeping_part_wakes_when_a_falling_one_lands_on_it_and_far_ones_sleep_on(floor_world):
    w = floor_world
    below, far = settled(w, [box(w, 0.03, [0, 0, 0.03]), box(w, 0.03, [0.4, 0, 0.03])])
    with SleepingParts(w, [below, far]) as sleeping:
        assert w.p.getDynamicsInfo(below, -1)[0] == 0.0 and sleeping.awake == []
        dropped = box(w, 0.02, [0.01, 0, 0.2])
        sleeping.track([dropped])
        w.step(120)
        assert below in sleeping.awake and sleeping.woken == 1
        assert w.p.getDynamicsInfo(below, -1)[0] == pytest.approx(0.2)  # simulated again
        assert far not in sleeping.awake and w.p.getDynamicsInfo(far, -1)[0] == 0.0
    assert w.p.getDynamicsInfo(far, -1)[0] == pytest.approx(0.2)  # every part thawed at exit
    assert w.step_hooks == []


def test_a_mover_wakes_what_it_pushes_and_a_part_back_at_rest_can_sleep_again(floor_world):
    w = floor_world
    target = settled(w, [box(w, 0.03, [0, 0, 0.03])])[0]
    pusher = box(w, 0.03, [-0.1, 0, 0.03], mass_kg=5.0)
    start = np.array(w.p.getBasePositionAndOrientation(target)[0])
    with SleepingParts(w, [target], movers=[pusher]) as sleeping:
        for _ in range(60):
            w.p.resetBaseVelocity(pusher, [0.5, 0, 0])
            w.step()
        assert sleeping.woken == 1
        moved_m = np.linalg.norm(np.array(w.p.getBasePositionAndOrientation(target)[0]) - start)
        assert moved_m > 0.01  # pushed, not a wall
        w.p.resetBaseVelocity(pusher, [-0.5, 0, 0])
        w.step(240)
        sleeping.sleep([b for b in sleeping.awake if at_rest(w, b)])
        assert target not in sleeping.awake and w.p.getDynamicsInfo(target, -1)[0] == 0.0


def test_a_part_settling_slowly_into_a_sleeping_one_does_not_wake_it(floor_world):
    """The cascade: a woken part settles into its neighbours at a few mm/s; waking on that woke whole piles."""
    w = floor_world
    sleeper, creeper = settled(w, [box(w, 0.03, [0, 0, 0.03]), box(w, 0.03, [-0.0605, 0, 0.03])])
    w.p.changeDynamics(creeper, -1, lateralFriction=0.0)  # it slides on at the speed given
    with SleepingParts(w, [sleeper]) as sleeping:
        sleeping.track([creeper])
        for _ in range(120):
            w.p.resetBaseVelocity(creeper, [WAKE_SPEED_M_S / 2, 0, 0])
            w.step()
        assert sleeper in contact_bodies(w, creeper) and sleeping.woken == 0
