"""The World: owns one PyBullet client in DIRECT mode and the physics settings.

Every body, camera and tool takes a World; no library code touches PyBullet's module-global client.
"""
from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import functools
import logging
import os
import sys


@contextlib.contextmanager
def _quiet_stdout():
    """Silence what PyBullet's C code prints (build time on stderr, argv on stdout) at import and connect."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    try:
        with open(os.devnull, "w") as null:
            for fd in saved:
                os.dup2(null.fileno(), fd)
        yield
    finally:
        ctypes.CDLL(None).fflush(None)  # C stdio buffers still hold the text: flush it into /dev/null
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)


with _quiet_stdout():
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

log = logging.getLogger(__name__)


class CachedBulletClient(BulletClient):
    """A BulletClient that binds each PyBullet function to its client once, not on every call.

    ``BulletClient.__getattr__`` looks the function up, tests it with ``inspect.isbuiltin`` and
    wraps it in a new ``functools.partial`` at every attribute access; the planner's validity
    checker and the execution's contact queries make hundreds of thousands of such calls per pick.
    The bound partial is the same call, kept in the instance dictionary after its first use.
    """

    def __getattr__(self, name):
        attribute = super().__getattr__(name)
        if name != "disconnect" and isinstance(attribute, functools.partial):
            self.__dict__[name] = attribute
        return attribute


@dataclasses.dataclass(frozen=True)
class PhysicsSettings:
    """Physics parameters, set explicitly rather than left to PyBullet's defaults."""

    time_step_s: float = 1.0 / 240.0
    """Simulation step, seconds."""
    gravity_m_s2: float = 9.81
    """Magnitude of gravity along world -z, m/s^2 (PyBullet's default is 0)."""
    solver_iterations: int = 50
    """Constraint-solver iterations per step."""
    lateral_friction: float = 0.6
    """Default Coulomb friction coefficient for parts and bin."""
    spinning_friction: float = 0.002
    """Torsional friction, N*m per N (PyBullet's default 0 lets lying cylinders spin forever)."""
    rolling_friction: float = 0.0002
    """Rolling friction, m (PyBullet's default 0 lets round parts roll forever)."""
    restitution: float = 0.0
    """Bounciness of parts."""
    linear_damping: float = 0.1
    """Velocity damping of free bodies, 1/s (PyBullet's default 0.04 lets piles creep for seconds)."""
    angular_damping: float = 0.1
    """Angular velocity damping of free bodies, 1/s."""
    friction_anchors: bool = True
    """Bullet's friction anchors on every body: friction also corrects the drift of a contact point,
    so a part at rest stays where it lies. Without them the velocity-level friction lets a respawned
    dense pile creep: 6-32 of about 50 parts moved over 1 mm within 2 s with nothing touching them."""


class World:
    """One PyBullet physics world in DIRECT mode; a context manager that disconnects on exit.

    ``world.p`` is the BulletClient; pass the World to whatever needs physics.
    """

    def __init__(self, settings: PhysicsSettings | None = None):
        self.settings = settings or PhysicsSettings()
        with _quiet_stdout():
            self.p = CachedBulletClient(connection_mode=pybullet.DIRECT)
        s = self.settings
        self.p.setGravity(0.0, 0.0, -s.gravity_m_s2)
        self.p.setPhysicsEngineParameter(
            fixedTimeStep=s.time_step_s,
            numSolverIterations=s.solver_iterations,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
        )
        self.sim_time_s = 0.0
        self.step_hooks: list = []
        """Callables run after every physics step (see :class:`cell.sleeping.SleepingParts`)."""

    # -- lifetime -------------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if getattr(self, "p", None) is not None:
            try:
                self.p.disconnect()
            except pybullet.error:
                pass
            self.p = None

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        self.close()

    # -- stepping and state ---------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance the simulation by ``n`` fixed steps, running ``step_hooks`` after each."""
        for _ in range(n):
            self.p.stepSimulation()
            for hook in self.step_hooks:
                hook()
        self.sim_time_s += n * self.settings.time_step_s

    def save_state(self) -> int:
        """Snapshot of all bodies' state in memory; pass the id to :meth:`restore_state`."""
        return self.p.saveState()

    def restore_state(self, state_id: int) -> None:
        """Return every body to a snapshot taken by :meth:`save_state` (same bodies must exist)."""
        self.p.restoreState(stateId=state_id)

    def set_dynamics_defaults(self, body_id: int, link: int = -1) -> None:
        """Apply the world's friction and restitution defaults to one body link."""
        s = self.settings
        self.p.changeDynamics(
            body_id,
            link,
            lateralFriction=s.lateral_friction,
            spinningFriction=s.spinning_friction,
            rollingFriction=s.rolling_friction,
            restitution=s.restitution,
            linearDamping=s.linear_damping,
            angularDamping=s.angular_damping,
            frictionAnchor=int(s.friction_anchors),
        )

    def freeze(self, body: int) -> tuple[float, tuple]:
        """Make a body static (its resting contacts then cost nothing) and stop it; returns its
        (mass, inertia) for :meth:`thaw`."""
        saved = self.p.getDynamicsInfo(body, -1)[:3:2]
        self.p.changeDynamics(body, -1, mass=0.0)
        # a zero-mass body keeps its velocity: a resting part's jitter would drift it, static,
        # into its neighbours for as long as it is frozen
        self.p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        return saved

    def thaw(self, body: int, saved: tuple[float, tuple]) -> None:
        """Give a frozen body back the (mass, inertia) :meth:`freeze` returned, at rest."""
        mass, inertia = saved
        self.p.changeDynamics(body, -1, mass=mass, localInertiaDiagonal=inertia)
        self.p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    @contextlib.contextmanager
    def frozen(self, body_ids):
        """Bodies static for the duration (:meth:`freeze`), thawed afterwards."""
        saved = {b: self.freeze(b) for b in body_ids}
        try:
            yield
        finally:
            for b, s in saved.items():
                self.thaw(b, s)
