import numpy as np
import pytest

from cell.mesh_import import part_from_mesh_file
from cell.part_catalog import get_part


def test_user_mesh_is_decomposed_and_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path / "cache"))
    ref = get_part("u_bracket")
    mesh_mm = ref.mesh.copy()
    mesh_mm.apply_scale(1000.0)
    path = tmp_path / "my_bracket.stl"
    mesh_mm.export(path)
    part = part_from_mesh_file(path, "my_bracket")
    assert len(part.pieces) >= 2, "a concave U must not collapse into one convex hull"
    assert part.mass_kg == pytest.approx(ref.mass_kg, rel=0.01)
    assert list((tmp_path / "cache" / "coacd").glob("*.npz"))

    import coacd

    def boom(*a, **k):
        raise AssertionError("coacd ran again despite the cache")

    monkeypatch.setattr(coacd, "run_coacd", boom)
    again = part_from_mesh_file(path, "my_bracket")
    assert len(again.pieces) == len(part.pieces)
    assert np.allclose(again.pieces[0].vertices, part.pieces[0].vertices)


def test_bad_mesh_files_are_rejected(tmp_path):
    with pytest.raises(FileNotFoundError):
        part_from_mesh_file(tmp_path / "missing.stl", "x")
    bad = tmp_path / "part.step"
    bad.write_text("not a mesh")
    with pytest.raises(ValueError, match="unsupported mesh format"):
        part_from_mesh_file(bad, "x")
