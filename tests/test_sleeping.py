"""Parts that sleep until touched: frozen while untouched, woken by a moving body's contact."""
import numpy as np
import pytest

from cell.sleeping import (RESLEEP_AFTER_S, WAKE_SPEED_M_S, SleepingParts, at_rest, contact_bodies, resting_on_something,
                           settle_sleeping)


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
    with SleepingParts(w, [below, far], resleep_after_s=None) as sleeping:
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
    with SleepingParts(w, [sleeper], resleep_after_s=None) as sleeping:  # the creeper stopped by the wall stays awake
        sleeping.track([creeper])
        for _ in range(120):
            w.p.resetBaseVelocity(creeper, [WAKE_SPEED_M_S / 2, 0, 0])
            w.step()
        assert sleeper in contact_bodies(w, creeper) and sleeping.woken == 0


def mass(world, body):
    return world.p.getDynamicsInfo(body, -1)[0]


def test_a_woken_part_sleeps_again_after_a_while_at_rest_but_not_while_the_mover_touches_it(floor_world):
    w = floor_world
    nudged, leaning = settled(w, [box(w, 0.03, [0, 0, 0.03]), box(w, 0.03, [0.4, 0, 0.03])])
    pusher = box(w, 0.03, [-0.1, 0, 0.03], mass_kg=5.0)
    arm = box(w, 0.03, [0.4, 0, 0.09], mass_kg=0.05)  # a mover resting on ``leaning``
    with SleepingParts(w, [nudged, leaning], movers=[arm, pusher]) as sleeping:
        for _ in range(40):
            w.p.resetBaseVelocity(pusher, [0.5, 0, 0])
            w.step()
        w.p.resetBasePositionAndOrientation(pusher, [-0.5, 0, 0.03], [0, 0, 0, 1])
        assert nudged in sleeping.awake and leaning in sleeping.awake and mass(w, nudged) > 0
        w.step(int(2 * RESLEEP_AFTER_S / w.settings.time_step_s) + 60)  # time to stop, then the rest time
        assert at_rest(w, leaning)
        assert nudged not in sleeping.awake and mass(w, nudged) == 0.0  # asleep again
        assert leaning in sleeping.awake and mass(w, leaning) > 0  # the mover still touches it
        w.p.removeBody(arm)
        sleeping.movers.remove(arm)
        w.step(int(RESLEEP_AFTER_S / w.settings.time_step_s) + 10)
        assert leaning not in sleeping.awake
        woken = sleeping.woken
        x = w.p.getBasePositionAndOrientation(nudged)[0][0]
        w.p.resetBasePositionAndOrientation(pusher, [x - 0.1, 0, 0.03], [0, 0, 0, 1])
        for _ in range(40):  # a part put back to sleep wakes again when pushed
            w.p.resetBaseVelocity(pusher, [0.5, 0, 0])
            w.step()
        assert sleeping.woken > woken


def test_keep_awake_parts_never_sleep_again(floor_world):
    w = floor_world
    target = settled(w, [box(w, 0.03, [0, 0, 0.03])])[0]
    with SleepingParts(w, [], keep_awake=[target]) as sleeping:
        sleeping.track([target])
        w.step(int(3 * RESLEEP_AFTER_S / w.settings.time_step_s))
        assert sleeping.awake == [target] and mass(w, target) > 0


def test_settle_sleeping_lets_a_part_whose_support_went_fall_while_the_rest_sleep(floor_world):
    w = floor_world
    support, far = settled(w, [box(w, 0.03, [0, 0, 0.03]), box(w, 0.03, [0.4, 0, 0.03])])
    wall = w.p.createMultiBody(0, w.p.createCollisionShape(w.p.GEOM_BOX, halfExtents=[0.01, 0.1, 0.1]),
                               basePosition=[0.0301, 0, 0.1])
    on_top = settled(w, [box(w, 0.02, [0.01, 0, 0.081])])[0]
    assert wall in contact_bodies(w, on_top)  # it would count as resting on something once its support went
    stepped = []
    w.p.removeBody(support)  # the pick took it
    w.step_hooks.append(lambda: stepped.append(w.p.getDynamicsInfo(far, -1)[0]))
    report = settle_sleeping(w, [on_top, far])
    assert report.settled
    assert w.p.getBasePositionAndOrientation(on_top)[0][2] == pytest.approx(0.02, abs=2e-3)  # fell to the floor
    assert 0.0 in stepped  # the far part slept meanwhile
    assert mass(w, far) == pytest.approx(0.2) and w.step_hooks[1:] == []  # and is thawed after
