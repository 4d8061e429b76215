import numpy as np
import pytest

from cell.part_catalog import FAMILIES, HELD_OUT, PART_NAMES, UnknownPart, get_part
from cell.symmetry import axis_permutation_rotations, surface_deviation_m, symmetry_transforms


def axis_aligned_rotations():
    """The 24 proper rotations that permute and flip the model axes, as 4x4."""
    out = []
    for R in axis_permutation_rotations():
        T = np.eye(4)
        T[:3, :3] = R
        out.append(T)
    return out


def is_listed_symmetry(model, T):
    R = T[:3, :3]
    if any(np.allclose(R, S[:3, :3], atol=1e-6) for S in model.symmetries_discrete) or np.allclose(R, np.eye(3)):
        return True
    for axis in model.symmetries_continuous:  # rotation about the axis, optionally combined with a discrete one
        for D in [np.eye(4)] + list(model.symmetries_discrete):
            M = R @ D[:3, :3].T
            if np.allclose(M @ axis, axis, atol=1e-6):
                return True
    return False


def test_catalog_size_families_and_held_out():
    assert len(PART_NAMES) == 18
    assert len(FAMILIES) >= 6
    assert {"brackets", "sleeves", "caps", "clips", "housings", "clamps", "machined"} <= set(FAMILIES)
    assert len(HELD_OUT) == 3
    assert len({get_part(n).family for n in HELD_OUT}) == 3


@pytest.mark.parametrize("name", PART_NAMES)
def test_part_is_watertight_metric_and_centred(name):
    m = get_part(name)
    assert m.mesh.is_watertight and m.mesh.volume > 0
    assert 0.02 < m.diameter_m < 0.12  # metres, industrial part scale
    assert m.mass_kg == pytest.approx(m.mesh.volume * m.density_kg_m3, rel=1e-6)
    assert np.allclose(m.mesh.center_mass, 0.0, atol=1e-6)
    assert all(p.is_convex for p in m.pieces)
    # the collision pieces are the part: every surface point lies in (or on) some convex piece
    pts = m.sample_surface(500, np.random.default_rng(0))
    inside = np.zeros(len(pts), bool)
    for p in m.pieces:
        offsets = np.einsum("fk,nk->nf", p.face_normals, pts) - np.sum(p.face_normals * p.triangles[:, 0], axis=1)
        inside |= np.all(offsets <= 1e-4, axis=1)
    assert inside.all()
    assert m.material in ("matte", "dark", "specular")


@pytest.mark.parametrize("name", PART_NAMES)
def test_symmetries_map_model_onto_itself_and_are_complete(name):
    m = get_part(name)
    rng = np.random.default_rng(1)
    surface = m.sample_surface(60000, rng)
    probe = m.sample_surface(1500, rng)
    baseline = surface_deviation_m(surface, np.eye(4), probe)
    tol = 2.5 * baseline + 3e-4
    for T in symmetry_transforms(m.symmetries_discrete, m.symmetries_continuous, continuous_steps=7):
        assert surface_deviation_m(surface, T, probe) < tol, "a listed symmetry moves the model off itself"
    for T in axis_aligned_rotations():  # completeness over the rotations that permute the axes
        if not is_listed_symmetry(m, T):
            assert surface_deviation_m(surface, T, probe) > 2e-3, f"unlisted symmetry {np.round(T[:3, :3])}"


def test_unknown_part_lists_available():
    with pytest.raises(UnknownPart) as e:
        get_part("gear")
    assert "gear" in str(e.value) and "l_bracket" in str(e.value)
