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
"""
from __future__ import annotations

import numpy as np

from cell.world import World

REST_SPEED_M_S = 0.005
REST_SPIN_RAD_S = 0.05
"""Slower than both, a part is at rest (and may sleep)."""
WAKE_SPEED_M_S = 0.02
WAKE_SPIN_RAD_S = 0.2
"""An awake part faster than either wakes the sleeping parts it touches."""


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
    exit. ``movers`` (the arm, say) always count as moving; ``awake`` lists the parts awake now."""

    def __init__(self, world: World, asleep, movers=()):
        self.world, self.movers = world, list(movers)
        self._initial = list(asleep)
        self._saved: dict[int, tuple] = {}
        self.awake: list[int] = []
        self.woken = 0
        """How many times a sleeping part was woken."""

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
                if b in self.awake:
                    self.awake.remove(b)

    def _wake(self, body: int) -> None:
        self.world.thaw(body, self._saved.pop(body))
        self.awake.append(body)
        self.woken += 1

    def _after_step(self) -> None:
        if not self._saved:
            return
        moving = self.movers + [b for b in self.awake
                                if not _slower_than(self.world, b, WAKE_SPEED_M_S, WAKE_SPIN_RAD_S)]
        for m in moving:
            for b in contact_bodies(self.world, m) & self._saved.keys():
                self._wake(b)
