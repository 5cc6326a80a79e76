"""Tests of the numpy software renderer: coverage, z-buffer, shading, blending, view placement."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from fmocap_jax.geometry import render

HEADLIGHT = (0.0, 0.0, -1.0)  # light from the viewer: intensity = n . view, no ambient needed
WHITE = (1.0, 1.0, 1.0)


def _sphere_in_image(radius: float, centre: tuple[float, float], subdivisions: int = 4):
    """An icosphere of `radius` pixels centred at image (x, y) = `centre`, at depth 1000."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    return sphere.vertices * radius + np.array([*centre, 1000.0]), sphere.faces


def _triangle(
    x0: float, y0: float, x1: float, y1: float, depth: float, tilt: float = 0.0
) -> np.ndarray:
    """(3, 3) right triangle, legs along the image axes; depth grows by `tilt` per pixel in x."""
    xy = np.array([[x0, y0], [x1, y0], [x0, y1]], dtype=np.float64)
    return np.column_stack([xy, depth + tilt * (xy[:, 0] - x0)])


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


def test_cube_front_face_covers_exact_pixel_square():
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    verts = cube.vertices * 100.0 + np.array(
        [100.3, 80.7, 500.0]
    )  # x in [50.3, 150.3], y in [30.7, 130.7]
    # Covered: centres j + 0.5 in [50.3, 150.3] -> columns 50..149;
    # i + 0.5 in [30.7, 130.7] -> rows 31..130.
    _, mask = render.render_mesh(verts, cube.faces, size=(200, 240), return_mask=True)
    rows, cols = np.nonzero(mask)
    assert mask.sum() == 100 * 100
    assert (cols.min(), cols.max(), rows.min(), rows.max()) == (50, 149, 31, 130)


def test_cube_at_yaw_45_covers_its_projected_area():
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    size = (200, 300)
    verts = render.orthographic_view(cube.vertices, size=size, yaw_deg=45.0, margin=0.1)
    _, mask = render.render_mesh(verts, cube.faces, size=size, return_mask=True)
    scale = 0.8 * size[0]  # the unit height limits the fit: 160 px per unit
    expected = (np.sqrt(2.0) * scale) * scale  # silhouette: a sqrt(2) x 1 rectangle
    assert mask.sum() == pytest.approx(expected, rel=0.01)


def test_sphere_silhouette_is_disc_of_right_radius():
    radius, centre = 60.0, (80.25, 70.75)
    verts, faces = _sphere_in_image(radius, centre)
    _, mask = render.render_mesh(verts, faces, size=(150, 170), return_mask=True)
    rows, cols = np.nonzero(mask)
    distance = np.hypot(cols + 0.5 - centre[0], rows + 0.5 - centre[1])
    assert mask.sum() == pytest.approx(np.pi * radius**2, rel=0.01)
    assert distance.max() <= radius
    yy, xx = np.mgrid[:150, :170]
    inner = np.hypot(xx + 0.5 - centre[0], yy + 0.5 - centre[1]) < 0.98 * radius
    assert mask[inner].all()


def test_large_mesh_renders_sphere_disc():
    """A 10k-vertex / 20k-face icosphere at 512 x 512 (the size the renderer is built for)."""
    sphere = trimesh.creation.icosphere(subdivisions=5)
    assert sphere.faces.shape == (20480, 3)
    verts = render.orthographic_view(sphere.vertices, size=(512, 512), margin=0.1)
    image, mask = render.render_mesh(verts, sphere.faces, size=(512, 512), return_mask=True)
    extent = np.ptp(verts[:, 0])
    assert mask.sum() == pytest.approx(np.pi * (extent / 2) ** 2, rel=0.01)
    assert image.shape == (512, 512, 3) and image.dtype == np.uint8


def test_smooth_shading_matches_sphere_normals():
    radius, centre = 80.0, (100.0, 100.0)
    verts, faces = _sphere_in_image(radius, centre)
    image, mask = render.render_mesh(
        verts,
        faces,
        size=(200, 200),
        color=WHITE,
        light_dir=HEADLIGHT,
        ambient=0.0,
        return_mask=True,
    )
    yy, xx = np.mgrid[:200, :200]
    r = np.hypot(xx + 0.5 - centre[0], yy + 0.5 - centre[1]) / radius
    inner = mask & (r < 0.9)
    expected = 255.0 * np.sqrt(1.0 - r[inner] ** 2)  # n . view of the true sphere
    assert np.abs(image[inner, 0] - expected).mean() < 1.5
    assert np.abs(image[inner, 0] - expected).max() < 8.0


def test_light_direction_brightens_the_lit_side():
    verts, faces = _sphere_in_image(50.0, (60.0, 60.0))
    image = render.render_mesh(
        verts, faces, size=(120, 120), light_dir=(-1.0, 0.0, -1.0), ambient=0.1
    )
    left, right = image[60, 25].astype(int), image[60, 95].astype(int)
    assert (left > right + 50).all()


@pytest.mark.parametrize("tilted_first", [True, False])
@pytest.mark.parametrize(("tilted_depth", "expected"), [(200.0, 255), (-50.0, 128)])
def test_zbuffer_keeps_nearer_triangle_colour(tilted_first, tilted_depth, expected):
    # Under a headlight the flat triangle (facing the viewer) has intensity 1 and the tilted one
    # (normal 60 degrees off the view axis) cos 60 = 0.5. They overlap on x, y >= 20, x + y <= 100,
    # where the flat one is at depth 100 and the tilted one entirely behind (200..339) or in front
    # (-50..89). Face order must not matter.
    flat = _triangle(10, 10, 90, 90, depth=100.0)
    tilted = _triangle(20, 20, 100, 100, depth=tilted_depth, tilt=np.sqrt(3.0))
    verts = np.concatenate((tilted, flat) if tilted_first else (flat, tilted))
    image = render.render_mesh(
        verts,
        np.array([[0, 1, 2], [3, 4, 5]]),
        size=(110, 110),
        color=WHITE,
        light_dir=HEADLIGHT,
        ambient=0.0,
    )
    assert (image[25:45, 25:45] == expected).all()
    assert (image[60:65, 12:18] == 255).all()  # flat only
    assert (image[22:26, 80:90] == 128).all()  # tilted only


def test_zbuffer_across_chunks(monkeypatch):
    verts, faces = _sphere_in_image(40.0, (50.0, 50.0), subdivisions=3)
    reference = render.render_mesh(verts, faces, size=(100, 100))
    monkeypatch.setattr(render, "_CHUNK", 97)  # many chunks, boxes split between them
    assert np.array_equal(render.render_mesh(verts, faces, size=(100, 100)), reference)


def test_rasterize_reports_nearest_face_and_depth():
    verts = np.concatenate([_triangle(0, 0, 40, 40, depth=5.0), _triangle(0, 0, 40, 40, depth=3.0)])
    face_id, depth = render.rasterize(verts, np.array([[0, 1, 2], [3, 4, 5]]), (50, 50))
    assert face_id[5, 5] == 1 and depth[5, 5] == 3.0
    assert face_id[45, 45] == -1 and depth[45, 45] == np.inf


def test_triangle_outside_image_renders_nothing():
    background = np.full((40, 50, 3), 17, np.uint8)
    faces = np.array([[0, 1, 2]])
    for verts in (
        _triangle(-100, -100, -10, -10, 1.0),
        _triangle(60, 5, 90, 30, 1.0),
        _triangle(5, 1e6, 40, 2e6, 1.0),
    ):
        image, mask = render.render_mesh(verts, faces, image=background, return_mask=True)
        assert not mask.any()
        assert np.array_equal(image, background)


def test_triangle_partly_outside_is_clipped():
    # Square [-20, 20) x [-20, 20) as two triangles: only the quadrant [0, 20) x [0, 20) is inside.
    square = np.array([[-20, -20, 1], [20, -20, 1], [20, 20, 1], [-20, 20, 1]], dtype=np.float64)
    _, mask = render.render_mesh(
        square, np.array([[0, 1, 2], [0, 2, 3]]), size=(30, 30), return_mask=True
    )
    assert mask[:20, :20].all() and mask.sum() == 400


def test_background_preserved_outside_mask_and_input_untouched():
    rng = np.random.default_rng(0)
    background = rng.integers(0, 256, size=(90, 110, 3), dtype=np.uint8)
    original = background.copy()
    verts, faces = _sphere_in_image(30.0, (50.0, 45.0))
    image, mask = render.render_mesh(verts, faces, image=background, return_mask=True)
    assert np.array_equal(background, original)
    assert np.array_equal(image[~mask], background[~mask])
    assert mask.sum() > 2000 and not np.array_equal(image[mask], background[mask])


@pytest.mark.parametrize("alpha", [0.0, 0.25, 1.0])
def test_alpha_blending(alpha):
    background = np.zeros((40, 40, 3), np.uint8)
    background[...] = (10, 100, 200)
    color = (0.2, 0.6, 1.0)
    verts = _triangle(0, 0, 80, 80, depth=1.0)
    image, mask = render.render_mesh(
        verts,
        np.array([[0, 1, 2]]),
        image=background,
        color=color,
        ambient=1.0,
        alpha=alpha,
        return_mask=True,
    )
    expected = np.rint(alpha * 255.0 * np.array(color) + (1.0 - alpha) * np.array([10, 100, 200]))
    assert mask.sum() > 500
    assert (image[mask] == expected.astype(np.uint8)).all()


def test_back_faces_are_lit_from_the_viewer_side():
    # The far half of a sphere is a bowl opening towards the viewer: all of it is seen from inside,
    # through back faces. Under a headlight its bottom must be as bright as a front face.
    verts, faces = _sphere_in_image(40.0, (50.0, 50.0))
    far_half = faces[verts[faces][:, :, 2].mean(axis=1) > 1000.0]
    image, mask = render.render_mesh(
        verts,
        far_half,
        size=(100, 100),
        color=WHITE,
        light_dir=HEADLIGHT,
        ambient=0.0,
        return_mask=True,
    )
    assert mask.sum() == pytest.approx(np.pi * 40.0**2, rel=0.02)
    assert image[45:55, 45:55].min() >= 250


def test_smooth_normal_blended_across_a_fold_still_faces_the_viewer():
    # A small flap folded over a large back-facing sheet: at their shared corners the vertex normal
    # points away from the viewer, and so does the blended normal inside the flap. It must be turned
    # to the viewer's side, not left to render black.
    verts = np.array([[10, 10, 5], [10, 90, 5], [40, 50, 5], [90, 50, 6]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [1, 0, 3]])  # flap faces the viewer, sheet faces away
    image = render.render_mesh(
        verts, faces, size=(100, 100), color=WHITE, light_dir=HEADLIGHT, ambient=0.0
    )
    assert image[50, 20].min() >= 240


def test_winding_does_not_change_the_image():
    verts, faces = _sphere_in_image(30.0, (40.0, 40.0), subdivisions=3)
    forward = render.render_mesh(verts, faces, size=(80, 80))
    flipped = render.render_mesh(verts, faces[:, ::-1], size=(80, 80))
    assert np.abs(forward.astype(int) - flipped.astype(int)).max() <= 1


def test_degenerate_and_non_finite_faces_draw_nothing_and_warn_nothing():
    good = _triangle(5, 5, 35, 35, depth=1.0)
    degenerate = np.array(
        [[10, 10, 1], [10, 10, 1], [10, 10, 1], [0, 0, 1], [20, 20, 1], [40, 40, 1]], float
    )
    non_finite = np.array([[1, 1, np.nan], [30, 1, 1], [1, 30, np.inf]])
    verts = np.concatenate([good, degenerate, non_finite])
    all_faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11], [0, 0, 1]])
    image = render.render_mesh(verts, all_faces, size=(40, 40))
    alone = render.render_mesh(good, np.array([[0, 1, 2]]), size=(40, 40))
    assert np.array_equal(image, alone)
    only_bad, mask = render.render_mesh(verts, all_faces[1:], size=(40, 40), return_mask=True)
    assert not mask.any() and (only_bad == 255).all()


def test_empty_faces_give_background():
    image, mask = render.render_mesh(
        np.zeros((0, 3)), np.zeros((0, 3), int), size=(8, 9), return_mask=True
    )
    assert image.shape == (8, 9, 3) and (image == 255).all() and not mask.any()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"camera": "perspective"},
        {"alpha": 1.5},
        {"ambient": -0.1},
        {"color": (0.5, 0.5)},
        {"color": (0.0, 0.0, 2.0)},
        {"light_dir": (0.0, 0.0, 0.0)},
        {"size": (10, 0)},
        {"image": np.zeros((10, 10, 3), np.float32)},
        {"image": np.zeros((10, 10, 3), np.uint8), "size": (11, 10)},
    ],
)
def test_bad_arguments_raise_value_error(kwargs):
    kwargs.setdefault("size", None if "image" in kwargs else (10, 10))
    with pytest.raises(ValueError):
        render.render_mesh(_triangle(1, 1, 5, 5, 1.0), np.array([[0, 1, 2]]), **kwargs)


def test_bad_faces_raise_value_error():
    verts = _triangle(1, 1, 5, 5, 1.0)
    with pytest.raises(ValueError, match="face indices"):
        render.render_mesh(verts, np.array([[0, 1, 3]]), size=(10, 10))
    with pytest.raises(ValueError, match="integer"):
        render.render_mesh(verts, np.array([[0.0, 1.0, 2.0]]), size=(10, 10))


AXES = np.array(
    [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
)  # origin, +x, +y, +z


def test_front_view_axes():
    origin, x, y, z = render.orthographic_view(AXES, size=(100, 100))
    assert (
        x[0] > origin[0] and np.isclose(x[1], origin[1]) and np.isclose(x[2], origin[2])
    )  # +x right
    assert y[1] < origin[1] and np.isclose(y[0], origin[0])  # +y up in the picture
    assert z[2] < origin[2] and np.allclose(z[:2], origin[:2])  # front (+z) nearest the viewer


def test_yaw_90_is_side_view_with_x_along_viewing_direction():
    origin, x, y, z = render.orthographic_view(AXES, size=(100, 100), yaw_deg=90.0)
    assert (
        np.allclose(x[:2], origin[:2]) and x[2] > origin[2]
    )  # +x points straight away from the viewer
    assert (
        z[0] > origin[0] and np.isclose(z[1], origin[1]) and np.isclose(z[2], origin[2])
    )  # front to the right
    assert y[1] < origin[1]


def test_pitch_90_looks_from_above():
    origin, _, y, z = render.orthographic_view(AXES, size=(100, 100), pitch_deg=90.0)
    assert np.allclose(y[:2], origin[:2]) and y[2] < origin[2]  # the top points at the viewer
    assert z[1] > origin[1]  # the front appears at the bottom of the picture


def test_orthographic_view_fits_box_with_margin():
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.5)).vertices + np.array([3.0, -1.0, 7.0])
    verts = render.orthographic_view(box, size=(100, 200), margin=0.1)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    # The height limits (80 px per unit); width 2 units -> 160 px, centred in 200.
    np.testing.assert_allclose([lo[0], hi[0], lo[1], hi[1]], [20, 180, 10, 90])
    np.testing.assert_allclose(
        [lo[2], hi[2]], [0.0, 0.5 * 80.0]
    )  # depth in pixels from the nearest


def test_orthographic_view_of_single_point_is_centred():
    verts = render.orthographic_view(np.array([[1.0, 2.0, 3.0]]), size=(10, 20))
    np.testing.assert_allclose(verts, [[10.0, 5.0, 0.0]])


def test_render_views_panels_share_scale_and_background():
    capsule = trimesh.creation.capsule(height=2.0, radius=0.5)  # axis along model z, 3 long, 1 wide
    image = render.render_views(
        capsule.vertices, capsule.faces, views=((0, 0), (90, 0)), size=(120, 160)
    )
    assert image.shape == (120, 320, 3) and image.dtype == np.uint8
    panels = image[:, :160], image[:, 160:]
    masks = [(p != render.VIEW_BACKGROUND).any(axis=2) for p in panels]
    assert (panels[0][0, 0] == render.VIEW_BACKGROUND).all()
    heights = [np.ptp(np.nonzero(m)[0]) + 1 for m in masks]  # in pixels
    widths = [np.ptp(np.nonzero(m)[1]) + 1 for m in masks]
    assert abs(heights[0] - heights[1]) <= 1  # front: the end cap disc; side: the capsule's width
    assert widths[1] == pytest.approx(
        3.0 * widths[0], rel=0.03
    )  # length 3 vs diameter 1, same scale


def test_render_views_needs_a_view():
    sphere = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(ValueError, match="views"):
        render.render_views(sphere.vertices, sphere.faces, views=())
