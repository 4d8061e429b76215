"""Joint-space paths with OMPL: RRTConnect over the arm's joint box, validity from the collision model.

The validity-checking resolution is a fraction of the space's extent (OMPL's convention); 0.001 of
a six-joint box is about 0.006 rad per check here, fine enough that no colliding state slips
between two checked ones (see PLATFORM-NOTES). Planning is seeded per call, so a seed fixes the path.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

CHECK_RESOLUTION = 0.001
ITERATIONS = 200
"""RRTConnect iterations before giving up. Measured on sparse picks: the paths a 1 s limit found
took 2 iterations (median), 16 (90th percentile), 68 at most; an iteration costs 0.01-0.1 s."""
SAFETY_TIMEOUT_S = 60.0
ou.setLogLevel(ou.LOG_WARN)


def _seed(seed: int) -> None:
    # OMPL warns that reseeding after the first draw is not deterministic; per process and with
    # one planner at a time it is (tested), so the message is silenced.
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(int(seed) % (2 ** 31 - 1) + 1)
    ou.setLogLevel(ou.LOG_WARN)


def plan_joint_path(q_start: np.ndarray, q_goal: np.ndarray, is_valid: Callable[[np.ndarray], bool],
                    lower_rad: np.ndarray, upper_rad: np.ndarray, seed: int = 0, iterations: int = ITERATIONS,
                    simplify: bool = True) -> np.ndarray | None:
    """(W, n) collision-free waypoints from ``q_start`` to ``q_goal`` (both included), or None.

    ``is_valid(q)`` is the collision model; straight joint-space segments between waypoints are
    valid at the checking resolution. RRTConnect stops after ``iterations`` planner iterations (not
    a time budget: on a loaded machine a time limit would change which paths are found, and so a
    campaign's results), with :data:`SAFETY_TIMEOUT_S` only as a guard. The path is shortened by
    OMPL's simplifier (a fixed number of steps, seeded: the same path on any machine load). A
    straight segment from start to goal that is free at the checking resolution is the path itself
    (two waypoints), without the search and the simplifier, which would check thousands of states to
    find that same segment.
    """
    q_start, q_goal = np.asarray(q_start, float), np.asarray(q_goal, float)
    n = len(q_start)
    if not (is_valid(q_start) and is_valid(q_goal)):
        return None
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(min(lower_rad[i], q_start[i], q_goal[i])))
        bounds.setHigh(i, float(max(upper_rad[i], q_start[i], q_goal[i])))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(lambda s: bool(is_valid(np.array([s[i] for i in range(n)]))))
    start, goal = space.allocState(), space.allocState()
    for i in range(n):
        start[i], goal[i] = float(q_start[i]), float(q_goal[i])
    ss.setStartAndGoalStates(start, goal)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(CHECK_RESOLUTION)
    ss.setPlanner(og.RRTConnect(si))
    _seed(seed)
    try:
        ss.setup()
        if si.checkMotion(start, goal):  # the straight segment is free: nothing shorter to find
            return np.array([q_start, q_goal])
        count = [0]

        def stop() -> bool:
            count[0] += 1
            return count[0] > iterations
        ss.solve(ob.plannerOrTerminationCondition(ob.PlannerTerminationCondition(stop),
                                                  ob.timedPlannerTerminationCondition(SAFETY_TIMEOUT_S)))
        if not ss.haveExactSolutionPath():
            return None
        path = ss.getSolutionPath()
        if simplify:
            # not ss.simplifySolution(seconds): a time budget makes the path depend on the machine's load
            og.PathSimplifier(si).simplifyMax(path)
        return np.array([[path.getState(k)[i] for i in range(n)] for k in range(path.getStateCount())])
    finally:
        ss.clear()
        del ss, si, space, bounds, start, goal

