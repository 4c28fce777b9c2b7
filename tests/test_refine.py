"""The dense non-rigid ICP of rigging.refine on a synthetic surface with a known deformation."""
import numpy as np

from rigging.geometry import SurfaceLocator
from rigging.refine import MeshWarp, mesh_nicp


def _grid(n=25, size=1.0):
    u = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(u, u)
    v = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.vstack([np.c_[a, b, d], np.c_[a, d, c]])
    return v, f


def _bump(v, h=0.15, s=0.25):
    out = v.copy()
    out[:, 2] = h * np.exp(-(v[:, 0] ** 2 + v[:, 1] ** 2) / s ** 2)
    return out


def test_mesh_nicp_fits_a_bump_and_warps_points():
    rv, rf = _grid(21)
    src = _bump(rv)
    tv, tf = _grid(41, 1.4)
    tgt = _bump(tv, h=0.2) + np.array([0.01, -0.02, 0.0])
    loc = SurfaceLocator(tgt, tf)
    fn = np.cross(tgt[tf[:, 1]] - tgt[tf[:, 0]], tgt[tf[:, 2]] - tgt[tf[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    x, resid = mesh_nicp(src, rf, src.copy(), loc, fn, np.zeros((0, 3)), np.zeros((0, 3)),
                         np.zeros((0, 3)), np.zeros((0, 3)), iod=0.6)
    _, _, _, d0 = loc.query(src)
    _, _, _, d1 = loc.query(x)
    assert np.median(d1) < 0.2 * np.median(d0) and resid < 0.01
    w = MeshWarp(src, rf, x)
    np.testing.assert_allclose(w(src[[10, 200]]), x[[10, 200]], atol=1e-9)
