import numpy as np
import pybullet
import pytest

from cell.world import PhysicsSettings, World


def test_world_sets_physics_explicitly_and_disconnects():
    w = World(PhysicsSettings(gravity_m_s2=9.81, time_step_s=1 / 240))
    assert np.allclose(w.p.getPhysicsEngineParameters()["gravityAccelerationZ"], -9.81)
    assert w.p.getPhysicsEngineParameters()["fixedTimeStep"] == pytest.approx(1 / 240)
    with w:
        pass
    assert w.p is None


def test_worlds_are_independent():
    with World() as a, World() as b:
        box = a.p.createMultiBody(1.0, a.p.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[0.05] * 3))
        assert a.p.getNumBodies() == 1 and b.p.getNumBodies() == 0
        assert box == 0


def test_save_and_restore_state(world):
    p = world.p
    body = p.createMultiBody(1.0, p.createCollisionShape(p.GEOM_SPHERE, radius=0.02), basePosition=[0, 0, 1])
    sid = world.save_state()
    world.step(120)
    fallen = p.getBasePositionAndOrientation(body)[0][2]
    assert fallen < 0.9
    world.restore_state(sid)
    assert p.getBasePositionAndOrientation(body)[0][2] == pytest.approx(1.0)


def test_a_frozen_body_stays_put_even_when_it_was_moving(world):
    """Zero mass alone keeps a body's velocity: a jittering part would drift, static, into its neighbours."""
    p = world.p
    body = p.createMultiBody(1.0, p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.02] * 3), basePosition=[0, 0, 1])
    p.resetBaseVelocity(body, [0.01, 0.0, 0.0], [0.0, 0.0, 0.1])
    with world.frozen([body]):
        world.step(240)
        pos, quat = p.getBasePositionAndOrientation(body)
        assert np.allclose(pos, [0, 0, 1], atol=1e-9) and np.allclose(quat, [0, 0, 0, 1], atol=1e-9)
    assert p.getDynamicsInfo(body, -1)[0] == pytest.approx(1.0)
    assert np.allclose(p.getBaseVelocity(body)[0], 0.0)


def test_the_cached_client_binds_each_function_to_its_own_world():
    with World() as a, World() as b:
        a.p.createMultiBody(1.0, a.p.createCollisionShape(pybullet.GEOM_SPHERE, radius=0.02))
        for _ in range(2):  # the second call is the cached function
            assert a.p.getNumBodies() == 1 and b.p.getNumBodies() == 0
        assert "getNumBodies" in vars(a.p) and vars(a.p)["getNumBodies"].keywords == {"physicsClientId": a.p._client}


def test_a_damaged_cached_part_file_is_written_again_and_the_part_spawns(tmp_path, monkeypatch):
    from cell.part_body import part_files, spawn_part
    from cell.part_catalog import get_part

    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path))
    model = get_part("stepped_block")
    col, vis = part_files(model)
    good = open(col).read()
    with World() as w:
        a = spawn_part(w, model, np.eye(4))
        open(col, "w").write("garbage\n")  # the same client has loaded the good file before
        b = spawn_part(w, model, np.eye(4))
    with World() as w:  # a fresh client meets the damaged file first
        open(col, "w").write("garbage\n")
        c = spawn_part(w, model, np.eye(4))
        assert w.p.getNumBodies() == 1 and c >= 0
    assert a >= 0 and b >= 0 and open(col).read() == good
