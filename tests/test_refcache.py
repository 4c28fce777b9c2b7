"""The reference's data on disk between processes (rigging.refcache): the same rigs, and a missing,
broken or unwritable cache only costs the time to build the data again."""
from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def sample_mesh():
    from rigging.mesh import load_mesh
    from rigging.reference import SAMPLE_PATH

    return load_mesh(SAMPLE_PATH)


def _fresh_rig(monkeypatch, mesh):
    """rig() in a process that has not built the reference's data yet."""
    import rigging.pipeline as P

    monkeypatch.setattr(P, "_CACHE", {})
    return P.rig(mesh)


def test_disk_cache_gives_the_same_rig_and_survives_a_broken_file(tmp_path, monkeypatch, sample_mesh):
    from rigging import refcache
    from rigging.pipeline import rig

    monkeypatch.setenv(refcache.CACHE_ENV, str(tmp_path))
    built = _fresh_rig(monkeypatch, sample_mesh)
    assert built.report["reference_cache"] == "built"
    files = list(tmp_path.glob("refcache-*.bin"))
    assert len(files) == 1
    assert rig(sample_mesh).report["reference_cache"] == "memory"

    read = _fresh_rig(monkeypatch, sample_mesh)
    assert read.report["reference_cache"] == "disk"
    for a, b in ((built.rig.weights, read.rig.weights), (built.rig.joints, read.rig.joints),
                 (built.rig.fp_positions, read.rig.fp_positions)):
        np.testing.assert_array_equal(a, b)

    whole = files[0].read_bytes()
    for broken in (b"not a cache file", whole[:len(whole) // 2], b""):  # foreign, cut short, empty
        files[0].write_bytes(broken)
        again = _fresh_rig(monkeypatch, sample_mesh)
        assert again.report["reference_cache"] == "built"
        np.testing.assert_array_equal(again.rig.weights, built.rig.weights)
        assert _fresh_rig(monkeypatch, sample_mesh).report["reference_cache"] == "disk"  # written again, whole
    assert not list(tmp_path.glob("*.tmp"))


def test_arrays_read_back_are_the_arrays_stored_and_writable(tmp_path, monkeypatch):
    """The file's arrays come back as copy-on-write views of it: equal, of the same dtype, shape
    and order, writable, and writing to them leaves the file as it was."""
    from rigging import refcache

    monkeypatch.setenv(refcache.CACHE_ENV, str(tmp_path))
    state = {"a": np.arange(10.0), "f": np.asfortranarray(np.arange(12).reshape(3, 4)),
             "strided": np.arange(20.0)[::3], "empty": np.zeros((0, 3)), "nested": [{"x": np.ones(3, np.float32)}, 7]}
    path = refcache.save("k" * 64, state)
    before = path.read_bytes()
    back = refcache.load("k" * 64)
    for k in ("a", "f", "strided", "empty"):
        assert back[k].dtype == state[k].dtype and back[k].shape == state[k].shape
        np.testing.assert_array_equal(back[k], state[k])
    assert back["f"].flags.f_contiguous and back["nested"][1] == 7
    np.testing.assert_array_equal(back["nested"][0]["x"], np.ones(3, np.float32))
    back["a"][0] = -1.0
    back["f"] += 1
    assert path.read_bytes() == before
    assert refcache.load("k" * 64)["a"][0] == 0.0
    assert refcache.load("j" * 64) is None  # another key: no file


def test_cache_off_or_unwritable_still_rigs(tmp_path, monkeypatch, sample_mesh):
    from rigging import refcache

    monkeypatch.setenv(refcache.CACHE_ENV, "off")
    assert refcache.cache_dir() is None
    assert _fresh_rig(monkeypatch, sample_mesh).report["reference_cache"] == "built"

    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    monkeypatch.setenv(refcache.CACHE_ENV, str(blocker / "cache"))  # a folder inside a file
    r = _fresh_rig(monkeypatch, sample_mesh)
    assert r.report["reference_cache"] == "built"
    assert np.isfinite(r.rig.fp_positions).all()


def test_cache_key_follows_the_reference_and_the_image_size():
    from rigging.refcache import cache_key

    v = np.arange(12.0).reshape(4, 3)
    f = np.array([[0, 1, 2], [1, 2, 3]])
    k = cache_key((v, f), (192, 192))
    assert k == cache_key((v.copy(), f.copy()), (192, 192))
    assert k != cache_key((v, f), (256, 256))
    v2 = v.copy()
    v2[3, 2] += 1e-12
    assert k != cache_key((v2, f), (192, 192))
    assert k != cache_key((v, f[::-1]), (192, 192))


def test_default_location_is_in_easyrigs_cache(monkeypatch, tmp_path):
    from rigging import refcache

    monkeypatch.delenv(refcache.CACHE_ENV, raising=False)
    monkeypatch.setenv("EASYRIG_CACHE", str(tmp_path))
    assert refcache.cache_dir() == tmp_path / "reference"


def test_prepare_reference_stores_both_methods(tmp_path, monkeypatch):
    import rigging.pipeline as P
    from rigging import refcache

    monkeypatch.setenv(refcache.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(P, "_CACHE", {})
    built = P.prepare_reference()
    # The full method's registration templates (the default human, its younger ages and its
    # one-ethnicity versions), the paper method's one.
    assert list(built)[:2] == ["full", "full (MakeHuman default human at 11 years)"] and len(built) == 8
    assert "full (MakeHuman default human, asian)" in built
    assert set(built.values()) == {"built"} and built["paper"] == "built"
    assert len(list(tmp_path.glob("refcache-*.bin"))) == 8
    monkeypatch.setattr(P, "_CACHE", {})
    assert set(P.prepare_reference().values()) == {"disk"}


def test_a_state_that_does_not_pickle_is_not_written(tmp_path, monkeypatch):
    from rigging import refcache

    monkeypatch.setenv(refcache.CACHE_ENV, str(tmp_path))
    assert refcache.save("k" * 64, {"rc": {"f": lambda: None}}) is None  # lambdas do not pickle
    assert not list(tmp_path.iterdir())
    assert refcache.load("k" * 64) is None


def test_the_refinement_finds_the_patch_caches_read_from_disk(tmp_path, monkeypatch):
    """Read back, the reference patch's operators, locator and boundary are the refinement's own
    caches of the patch arrays read (nothing is built again on the first rig of a process)."""
    import rigging.pipeline as P
    import rigging.refine as R
    from rigging import refcache

    monkeypatch.setenv(refcache.CACHE_ENV, str(tmp_path))
    ref = P.registration_rig(P._shared_default_reference())
    P._disk_ref_cache(ref, P.IMAGE_SIZE)  # built and written
    for name in ("_OPS", "_WARP_SRC", "_BOUNDARY"):  # a process that has built none of them
        monkeypatch.setattr(R, name, {})
    rc = P._disk_ref_cache(ref, P.IMAGE_SIZE)
    assert rc.source == "disk"
    fv, ff, _ = rc.patch
    reg, vf = R._mesh_operators(ff, len(fv), False)
    assert reg is rc.patch_caches["ops"][0] and vf is rc.patch_caches["ops"][1]
    assert R._cached_source(fv, ff)[0] is rc.patch_caches["source"][0]
    assert R._boundary(ff, int(ff.max()) + 1)[0] is rc.patch_caches["boundary"][0]
    # ... and they are what building them gives
    R._OPS.clear()
    reg2, vf2 = R._mesh_operators(ff, len(fv), False)
    assert reg2 is not reg
    assert abs(reg2 - reg).max() == 0 and abs(vf2 - vf).max() == 0
