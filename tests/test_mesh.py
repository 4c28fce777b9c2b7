"""Mesh loading, validation and saving (rigging/mesh.py)."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from rigging.errors import MeshError
from rigging.mesh import Mesh, face_components, load_mesh, save_mesh, validate_mesh


def grid(nx: int = 11, ny: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """A wavy nx-by-ny grid of vertices and its (nx-1)(ny-1) quads, as (v, 3) and (q, 4) arrays."""
    x, y = np.meshgrid(np.linspace(0.0, 1.0, nx), np.linspace(0.0, 1.0, ny))
    z = 0.1 * np.sin(3 * x) * np.cos(2 * y)
    vertices = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    idx = np.arange(nx * ny).reshape(ny, nx)
    quads = np.column_stack([idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()])
    return vertices, quads


def shuffled_sphere(seed: int = 0) -> trimesh.Trimesh:
    """An icosphere (162 vertices) with its vertices in a random order, coordinates float32-exact."""
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=2)
    perm = rng.permutation(len(sphere.vertices))
    inverse = np.argsort(perm)
    vertices = sphere.vertices[perm].astype(np.float32).astype(np.float64)
    return trimesh.Trimesh(vertices=vertices, faces=inverse[sphere.faces], process=False)


def write_obj(path, vertices, polys, *, uv=None, uv_index=None, normals=True) -> None:
    lines = ["# test", "mtllib none.mtl", "o thing"]
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices).tolist()]
    if uv is not None:
        lines += [f"vt {s!r} {t!r}" for s, t in np.asarray(uv).tolist()]
    if normals:
        lines.append("vn 0 0 1")
    lines.append("s off")
    for k, poly in enumerate(polys):
        corners = []
        for c, i in enumerate(poly):
            t = "" if uv is None else str((uv_index[k][c] if uv_index is not None else i) + 1)
            n = "/1" if normals else ""
            corners.append(f"{i + 1}/{t}{n}" if (uv is not None or normals) else f"{i + 1}")
        lines.append("f " + " ".join(corners))
    path.write_text("\n".join(lines) + "\n")


def assert_one_line_error(exc: pytest.ExceptionInfo, path, *words: str) -> None:
    message = str(exc.value)
    assert "\n" not in message
    assert str(path) in message
    for word in words:
        assert word.lower() in message.lower(), f"{word!r} not in {message!r}"


# --- every format loads and keeps the vertex order -----------------------------------------


def test_obj_quads_uv_normals_keep_vertex_order(tmp_path):
    vertices, quads = grid()
    uv = vertices[:, :2] * 0.5
    path = tmp_path / "grid.obj"
    write_obj(path, vertices, quads, uv=uv)
    mesh = load_mesh(path)
    np.testing.assert_array_equal(mesh.vertices, vertices)  # repr() coordinates: exact
    assert mesh.faces.shape == (2 * len(quads), 3)
    # Fan triangulation of quad (a, b, c, d): (a, b, c) and (a, c, d).
    np.testing.assert_array_equal(mesh.faces[0], quads[0][[0, 1, 2]])
    np.testing.assert_array_equal(mesh.faces[1], quads[0][[0, 2, 3]])
    np.testing.assert_array_equal(mesh.uv, uv)
    assert mesh.path == str(path)


def test_obj_uv_seam_keeps_vertices_and_drops_uv(tmp_path):
    """trimesh would split vertex 0 at the seam; easyrig keeps one vertex per 'v' line."""
    vertices, quads = grid()
    uv = np.vstack([vertices[:, :2], [[0.9, 0.9]]])
    uv_index = quads.copy()
    uv_index[-1, 1] = len(vertices)  # one corner of the last quad uses a second UV
    path = tmp_path / "seam.obj"
    write_obj(path, vertices, quads, uv=uv, uv_index=uv_index)
    mesh = load_mesh(path)
    assert len(mesh.vertices) == len(vertices) == 121
    np.testing.assert_array_equal(mesh.vertices, vertices)
    assert mesh.uv is None


def test_obj_negative_indices_and_polygons(tmp_path):
    vertices, quads = grid()
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    n = len(vertices)
    lines += ["f " + " ".join(str(i - n) for i in q) for q in quads]  # relative indices
    lines.append(f"f {n - 10} {n - 9} {n - 8} {n - 7} {n - 6}")  # a pentagon (fan: 3 triangles)
    path = tmp_path / "relative.obj"
    path.write_text("\n".join(lines) + "\n")
    mesh = load_mesh(path)
    assert len(mesh.faces) == 2 * len(quads) + 3
    np.testing.assert_array_equal(mesh.faces[:2], [quads[0][[0, 1, 2]], quads[0][[0, 2, 3]]])


@pytest.mark.parametrize("ext", ["ply", "off", "glb"])
def test_indexed_formats_keep_vertex_order(tmp_path, ext):
    sphere = shuffled_sphere(seed=1)
    path = tmp_path / f"sphere.{ext}"
    sphere.export(path)
    mesh = load_mesh(path)
    np.testing.assert_allclose(mesh.vertices, sphere.vertices, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(mesh.faces, sphere.faces)


def test_off_with_quads(tmp_path):
    vertices, quads = grid()
    lines = ["OFF", f"{len(vertices)} {len(quads)} 0"]
    lines += [f"{x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    lines += ["4 " + " ".join(map(str, q)) for q in quads]
    path = tmp_path / "grid.off"
    path.write_text("\n".join(lines) + "\n")
    mesh = load_mesh(path)
    np.testing.assert_allclose(mesh.vertices, vertices, atol=1e-12)
    assert len(mesh.faces) == 2 * len(quads)
    # each quad's two triangles cover its area: total area equals the quads'
    tri_area = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).area
    quad_tris = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    assert tri_area == pytest.approx(trimesh.Trimesh(vertices, quad_tris, process=False).area, rel=1e-12)


def test_stl_corners_merged_in_first_appearance_order(tmp_path):
    sphere = shuffled_sphere(seed=2)
    path = tmp_path / "sphere.stl"
    sphere.export(path)
    mesh = load_mesh(path)
    assert len(mesh.vertices) == 162
    assert len(mesh.faces) == 320
    # Same triangles, corner for corner, as the source.
    np.testing.assert_allclose(mesh.vertices[mesh.faces], sphere.vertices[sphere.faces], atol=1e-7)
    # Vertex k is the k-th distinct corner met in the file.
    first_corners = mesh.faces.reshape(-1)
    _, first = np.unique(first_corners, return_index=True)
    np.testing.assert_array_equal(first_corners[np.sort(first)], np.arange(162))


def test_glb_scene_is_concatenated_with_node_transforms(tmp_path):
    a = trimesh.creation.icosphere(subdivisions=2)
    b = trimesh.creation.icosphere(subdivisions=1)
    scene = trimesh.Scene()
    scene.add_geometry(a, node_name="a", geom_name="a")
    shift = trimesh.transformations.translation_matrix([3.0, 0.0, 0.0])
    scene.add_geometry(b, node_name="b", geom_name="b", transform=shift)
    path = tmp_path / "scene.glb"
    scene.export(path)
    mesh = load_mesh(path)
    assert len(mesh.vertices) == 162 + 42
    assert len(mesh.faces) == 320 + 80
    parts = mesh.parts()
    assert np.bincount(parts).tolist() == [320, 80]
    moved = mesh.vertices[np.unique(mesh.faces[parts == 1])]
    assert moved[:, 0].mean() == pytest.approx(3.0, abs=1e-6)


def test_ply_uv_loaded(tmp_path):
    sphere = shuffled_sphere(seed=3)
    uv = np.random.default_rng(3).random((162, 2)).astype(np.float32).astype(np.float64)
    sphere.visual = trimesh.visual.TextureVisuals(uv=uv)
    path = tmp_path / "uv.ply"
    sphere.export(path)
    mesh = load_mesh(path)
    assert mesh.uv is not None
    np.testing.assert_allclose(mesh.uv, uv, atol=1e-7)


# --- cleaning ------------------------------------------------------------------------------


def test_degenerate_and_duplicate_faces_dropped_in_order():
    vertices, quads = grid()
    faces = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    vertices = vertices.copy()
    vertices[:3, 2] = 0.0  # the first three vertices of row 0 now lie on the x axis
    collinear = np.array([0, 1, 2])
    extra = np.array([
        [5, 5, 6],                 # repeated index
        collinear,                 # zero area
        faces[7][[1, 2, 0]],       # duplicate of face 7, rotated
        faces[9][[2, 1, 0]],       # duplicate of face 9, flipped
    ])
    all_faces = np.vstack([faces[:50], extra, faces[50:]])
    mesh = validate_mesh(vertices, all_faces)
    np.testing.assert_array_equal(mesh.faces, faces)
    assert len(mesh.vertices) == 121  # no vertex removed


def test_unreferenced_vertices_are_kept(tmp_path):
    vertices, quads = grid()
    vertices = np.vstack([vertices, [[9.0, 9.0, 9.0]]])
    path = tmp_path / "loose.obj"
    write_obj(path, vertices, quads, normals=False)
    mesh = load_mesh(path)
    assert len(mesh.vertices) == 122
    np.testing.assert_array_equal(mesh.vertices[-1], [9.0, 9.0, 9.0])


def test_face_components_largest_first():
    faces = np.array([[0, 1, 2], [10, 11, 12], [2, 3, 0], [11, 12, 13], [3, 4, 0], [20, 21, 22]])
    np.testing.assert_array_equal(face_components(faces, 23), [0, 1, 0, 1, 0, 2])


# --- saving --------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", ["obj", "ply", "off"])
def test_save_then_load_keeps_order(tmp_path, ext):
    sphere = shuffled_sphere(seed=4)
    path = tmp_path / f"out.{ext}"
    save_mesh((sphere.vertices, sphere.faces), path)
    mesh = load_mesh(path)
    np.testing.assert_allclose(mesh.vertices, sphere.vertices, atol=1e-7)
    np.testing.assert_array_equal(mesh.faces, sphere.faces)
    assert [p.name for p in tmp_path.iterdir()] == [f"out.{ext}"]  # no temporary left


def test_save_obj_exact_with_uv(tmp_path):
    vertices, quads = grid()
    faces = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    uv = vertices[:, :2] / 3.0
    path = tmp_path / "exact.obj"
    save_mesh(Mesh(vertices, faces, uv=uv), path)
    mesh = load_mesh(path)
    np.testing.assert_array_equal(mesh.vertices, vertices)
    np.testing.assert_array_equal(mesh.uv, uv)


def test_save_stl(tmp_path):
    sphere = shuffled_sphere(seed=5)
    path = tmp_path / "out.stl"
    save_mesh(Mesh(sphere.vertices, sphere.faces), path)
    mesh = load_mesh(path)
    np.testing.assert_allclose(mesh.vertices[mesh.faces], sphere.vertices[sphere.faces], atol=1e-7)


def test_save_errors_leave_nothing(tmp_path):
    sphere = shuffled_sphere()
    with pytest.raises(MeshError, match="does not exist"):
        save_mesh((sphere.vertices, sphere.faces), tmp_path / "missing" / "out.obj")
    with pytest.raises(MeshError, match="cannot write '.fbx'"):
        save_mesh((sphere.vertices, sphere.faces), tmp_path / "out.fbx")
    assert list(tmp_path.iterdir()) == []


# --- bad input: one-line MeshError naming the file, the problem and the fix ----------------


def test_missing_file(tmp_path):
    path = tmp_path / "nope.obj"
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "not found", "check the path")


def test_directory(tmp_path):
    path = tmp_path / "folder.obj"
    path.mkdir()
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "folder", "give the path")


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb"])
def test_empty_file(tmp_path, ext):
    path = tmp_path / f"empty.{ext}"
    path.write_bytes(b"")
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "empty", "re-export")


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb", "gltf"])
@pytest.mark.parametrize("seed", [0, 1])
def test_binary_garbage(tmp_path, ext, seed):
    path = tmp_path / f"junk.{ext}"
    path.write_bytes(np.random.default_rng(seed).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "re-export")


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "off", "glb"])
def test_truncated_file(tmp_path, ext):
    full = tmp_path / f"full.{ext}"
    shuffled_sphere().export(full)
    data = full.read_bytes()
    path = tmp_path / f"cut.{ext}"
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "re-export")


def test_unknown_extension(tmp_path):
    path = tmp_path / "face.fbx"
    path.write_text("whatever")
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "unknown mesh format", ".fbx", "convert")


@pytest.mark.parametrize("ext", ["obj", "ply"])
def test_point_cloud(tmp_path, ext):
    points = np.random.default_rng(0).normal(size=(500, 3))
    path = tmp_path / f"cloud.{ext}"
    if ext == "obj":
        path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in points))
    else:
        trimesh.PointCloud(points).export(path)
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "point cloud", "triangle mesh", "Poisson reconstruction", "500 points")


def test_nan_coordinates(tmp_path):
    vertices, quads = grid()
    vertices[7, 1] = np.nan
    vertices[9, 2] = np.inf
    path = tmp_path / "nan.obj"
    write_obj(path, vertices, quads)
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "2 vertices have NaN or infinite", "vertex 7", "fix or remove")


@pytest.mark.parametrize("bad", [999, 0])
def test_face_index_out_of_range(tmp_path, bad):
    vertices, quads = grid()
    path = tmp_path / "range.obj"
    write_obj(path, vertices, quads, normals=False)
    with path.open("a") as fh:
        fh.write(f"f 1 2 {bad}\n")
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "out of range", "121 vertices", "re-export")


def test_face_index_out_of_range_array():
    vertices, quads = grid()
    with pytest.raises(MeshError, match=r"<array>: face indices out of range: they span \[0, 121\]"):
        validate_mesh(vertices, np.vstack([quads[:, :3], [[0, 1, 121]]]))


def test_no_area(tmp_path):
    t = np.linspace(0.0, 1.0, 200)
    vertices = np.column_stack([t, 2 * t, -t])  # collinear
    faces = np.column_stack([np.arange(198), np.arange(1, 199), np.arange(2, 200)])
    path = tmp_path / "line.obj"
    write_obj(path, vertices, faces, normals=False)
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "zero area", "collinear", "export settings")


def test_too_few_vertices(tmp_path):
    path = tmp_path / "tetra.stl"
    trimesh.creation.icosphere(subdivisions=1).export(path)  # 42 vertices
    with pytest.raises(MeshError) as exc:
        load_mesh(path)
    assert_one_line_error(exc, path, "only 42 vertices", "fewer than the 100", "subdivide")
    assert len(load_mesh(path, min_vertices=42).vertices) == 42


def test_too_many_triangles(tmp_path):
    path = tmp_path / "big.ply"
    shuffled_sphere().export(path)
    with pytest.raises(MeshError) as exc:
        load_mesh(path, max_triangles=300)
    assert_one_line_error(exc, path, "320 triangles", "limit of 300", "decimate")


def test_validate_bad_shapes():
    with pytest.raises(MeshError, match=r"vertices must be an \(n, 3\) array; got shape \(10, 2\)"):
        validate_mesh(np.zeros((10, 2)), np.zeros((1, 3), int))
    with pytest.raises(MeshError, match="triangulate"):
        validate_mesh(np.zeros((10, 3)), np.zeros((1, 4), int))
    with pytest.raises(MeshError, match="must be integers"):
        validate_mesh(np.zeros((10, 3)), np.full((1, 3), 0.5))


_OBJ_CASES = {
    "triangle": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "crlf_quad": b"v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nv 1 1 0\r\nf 1 2 4 3\r\n",
    "uv": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
    "uv_normals": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0 0\nvt 1 0 0\nvt 0 1 0\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\n",
    "normals_no_newline": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1",
    "vertex_colours": b"v 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0 1 0 0\nf 1 2 3\n",
    "mixed_polygons": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 2 2 0\nf 1 2 3\nf 2 4 5 3\n",
    "zero_index": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n",
    "other_keys": b"mtllib a.mtl\no x\ng y\ns off\nusemtl m\nv 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nf 1 2 3\n",
    "float_index": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1.5 2 3\n",
    "comment_after_face": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 # c\n",
    "mixed_corner_styles": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2 3/1\n",
}


@pytest.mark.parametrize("name", sorted(_OBJ_CASES))
def test_fast_obj_parser_matches_line_by_line(name, monkeypatch):
    """The whole-array OBJ parser gives exactly what the line-by-line one gives, or defers to it."""
    from rigging import mesh as mesh_mod

    data = _OBJ_CASES[name]

    def parse():
        try:
            v, f, uv = mesh_mod._parse_obj(data, "x.obj")
        except MeshError as exc:
            return str(exc)
        return v.tolist(), f.tolist(), None if uv is None else uv.tolist()

    fast = parse()
    monkeypatch.setattr(mesh_mod, "_parse_obj_fast", lambda _data: None)
    assert fast == parse()


def test_fast_obj_parser_takes_the_common_files():
    from rigging import mesh as mesh_mod

    assert mesh_mod._parse_obj_fast(_OBJ_CASES["uv_normals"]) is not None
    assert mesh_mod._parse_obj_fast(_OBJ_CASES["float_index"]) is None
