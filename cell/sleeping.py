"""Parts that sleep (are static) until something moving touches them.

Bullet's own sleeping deactivates whole simulation islands (a pile in contact is one; not tried
here), and a pile awake is the largest cost of a pick (dense seed 0, 52 parts, one core: 12.1 ms a
step with every part awake, 2.7 ms with the ten nearest the centre awake and the rest frozen). Here a
sleeping part is frozen (:meth:`cell.world.World.freeze`); after every step each of the ``movers``
(the arm), and each awake part faster than ``WAKE_SPEED_M_S`` or turning faster than
``WAKE_SPIN_RAD_S``, wakes the sleeping parts it has contact points with. Bullet reports contact
points a little before bodies touch, so a part wakes as it is reached, at rest. A part woken from a
pile settles into its neighbours at a few mm/s; waking on that (the rest speed) woke the whole pile
in a cascade, hundreds of wakes a pick. Slower pushes meet a sleeping part as a wall.

A woken part sleeps again once it has been at rest for ``RESLEEP_AFTER_S`` while touching no mover
and none of the ``keep_awake`` parts (the target): most of the parts a pick wakes are nudged and
stop, and simulated on at rest they cost as much as moving ones (the first 10 picks of ``binpick
bench pick``, before this rule: per step a mean of 0.7-6.9 awake parts moving against 0.9-18.7 awake
at rest, by pick; 2.4 against 6.9 over the 10).
"""
from __future__ import annotations

import numpy as np

from cell.clutter import SettleParams, SettleReport, settle
from cell.world import World

REST_SPEED_M_S = 0.005
REST_SPIN_RAD_S = 0.05
"""Slower than both, a part is at rest (and may sleep)."""
WAKE_SPEED_M_S = 0.02
WAKE_SPIN_RAD_S = 0.2
"""An awake part faster than either wakes the sleeping parts it touches."""
RESLEEP_AFTER_S = 0.1
"""At rest this long (touching no mover and no ``keep_awake`` part), a woken part sleeps again."""
RESLEEP_CHECK_STEPS = 5
"""Physics steps between the checks for parts that may sleep again."""
FALL_START_S = 0.05
"""Simulated time every part is awake at the start of :func:`settle_sleeping`: one whose support has
gone is falling by then (0.5 m/s), far above the rest speed."""


def contact_bodies(world: World, body: int, link: int | None = None) -> set[int]:
    """The bodies in contact with ``body`` (with its link ``link`` if given), from one contact query
    rather than one per other body."""
    p = world.p
    pts = p.getContactPoints(bodyA=body) if link is None else p.getContactPoints(bodyA=body, linkIndexA=link)
    return {c[2] for c in pts}


def _slower_than(world: World, body: int, speed_m_s: float, spin_rad_s: float) -> bool:
    lin, ang = world.p.getBaseVelocity(body)
    return np.linalg.norm(lin) < speed_m_s and np.linalg.norm(ang) < spin_rad_s


def at_rest(world: World, body: int) -> bool:
    """The body moves slower than ``REST_SPEED_M_S`` and turns slower than ``REST_SPIN_RAD_S``."""
    return _slower_than(world, body, REST_SPEED_M_S, REST_SPIN_RAD_S)


def resting_on_something(world: World, bodies) -> list[int]:
    """The ``bodies`` that are at rest and touch something (contacts refreshed first): the ones that
    may sleep. A part held still in mid-air, or one still moving, is left awake."""
    world.p.performCollisionDetection()
    return [b for b in bodies if at_rest(world, b) and contact_bodies(world, b)]


class SleepingParts:
    """A context manager: ``asleep`` (body ids) frozen from entry until touched, every part thawed at
    exit. ``movers`` (the arm, say) always count as moving; ``awake`` lists the parts awake now.
    ``keep_awake`` parts never sleep; the others sleep again after ``resleep_after_s`` at rest
    (None: a woken part stays awake)."""

    def __init__(self, world: World, asleep, movers=(), keep_awake=(), resleep_after_s: float | None = RESLEEP_AFTER_S):
        self.world, self.movers, self.keep_awake = world, list(movers), set(keep_awake)
        self._initial = list(asleep)
        self._saved: dict[int, tuple] = {}
        self.awake: list[int] = []
        self.woken = 0
        """How many times a sleeping part was woken."""
        self.resleep_steps = None if resleep_after_s is None else int(np.ceil(resleep_after_s / world.settings.time_step_s))
        self._rest_steps: dict[int, int] = {}
        self._steps = 0

    def __enter__(self) -> "SleepingParts":
        self.sleep(self._initial)
        self.world.step_hooks.append(self._after_step)
        return self

    def __exit__(self, *exc) -> None:
        self.world.step_hooks.remove(self._after_step)
        for b, saved in self._saved.items():
            self.world.thaw(b, saved)
        self._saved.clear()

    def track(self, bodies) -> None:
        """Watch awake ``bodies`` too: when they move fast enough, the sleeping parts they touch wake."""
        self.awake += [b for b in bodies if b not in self._saved and b not in self.awake]

    def sleep(self, bodies) -> None:
        """Freeze ``bodies`` (sleeping ones stay as they are) until something moving touches them."""
        for b in bodies:
            if b not in self._saved:
                self._saved[b] = self.world.freeze(b)
                self._rest_steps.pop(b, None)
                if b in self.awake:
                    self.awake.remove(b)

    def _sleep_the_still(self) -> None:
        """Count the steps each awake part has been at rest clear of the movers and ``keep_awake``;
        put to sleep those that reached ``resleep_steps``."""
        guarded = set(self.movers) | self.keep_awake
        for b in [b for b in self.awake if b not in self.keep_awake]:
            still = at_rest(self.world, b) and not (contact_bodies(self.world, b) & guarded)
            self._rest_steps[b] = self._rest_steps.get(b, 0) + RESLEEP_CHECK_STEPS if still else 0
            if self._rest_steps[b] >= self.resleep_steps:
                self.sleep([b])

    def _wake(self, body: int) -> None:
        self.world.thaw(body, self._saved.pop(body))
        self.awake.append(body)
        self.woken += 1

    def _after_step(self) -> None:
        self._steps += 1
        if self.resleep_steps is not None and self._steps % RESLEEP_CHECK_STEPS == 0:
            self._sleep_the_still()
        if not self._saved:
            return
        moving = self.movers + [b for b in self.awake
                                if not _slower_than(self.world, b, WAKE_SPEED_M_S, WAKE_SPIN_RAD_S)]
        for m in moving:
            for b in contact_bodies(self.world, m) & self._saved.keys():
                self._wake(b)


def settle_sleeping(world: World, bodies, params: SettleParams = SettleParams()) -> SettleReport:
    """:func:`cell.clutter.settle` of ``bodies``, simulating only what moves: after ``FALL_START_S``
    with all of them awake, those at rest on something sleep until touched (a pile after a pick:
    the parts beside the hole that lost their support fall into it, the rest only cost steps)."""
    world.step(int(round(FALL_START_S / world.settings.time_step_s)))
    still = resting_on_something(world, bodies)
    with SleepingParts(world, still) as sleeping:
        sleeping.track([b for b in bodies if b not in still])
        return settle(world, bodies, params)
