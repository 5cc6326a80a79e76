"""`--render` (`pipeline/overlay.py`): meshes over frames with a side view, and the frame writers."""

import cv2
import numpy as np
import pytest
import trimesh

from fmocap_jax.pipeline.overlay import (SCENE_FOCAL, FrameWriter, overlay_frame, scene_side_view_vertices,
                                         scene_vertices, side_view_vertices)
from fmocap_jax.pipeline.sources import open_source
from fmocap_jax.geometry.render import VIEW_BACKGROUND, render_mesh

SIZE = (120, 160)


def _background() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(40, 90, (*SIZE, 3), dtype=np.uint8)  # darker than any shaded mesh pixel


def _sphere(centre, radius):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    return np.asarray(mesh.vertices) + np.asarray(centre, np.float64), np.asarray(mesh.faces)


def _square(x0, y0, x1, y1, z_left, z_right):
    """A rectangle in the image frame whose depth goes linearly from z_left (at x0) to z_right."""
    vertices = np.array([[x0, y0, z_left], [x1, y0, z_right], [x1, y1, z_right], [x0, y1, z_left]], np.float64)
    return vertices, np.array([[0, 1, 2], [0, 2, 3]])


def _pixel_distance_to(centre):
    rows, cols = np.mgrid[:SIZE[0], :SIZE[1]]
    return np.hypot(cols + 0.5 - centre[0], rows + 0.5 - centre[1])


def test_mesh_lands_where_it_projects():
    image = _background()
    centre, radius = (60.0, 50.0, 0.0), 30.0
    out = overlay_frame(image, [_sphere(centre, radius)], side_view=False)
    assert out.shape == image.shape and out.dtype == np.uint8
    changed = (out != image).any(axis=-1)
    distance = _pixel_distance_to(centre)
    assert changed[distance < radius - 2].all()
    assert not changed[distance > radius + 1].any()
    np.testing.assert_array_equal(image, _background())  # the input is not modified


def test_alpha_blends_with_the_frame():
    image = _background()
    mesh = _sphere((80.0, 60.0, 0.0), 25.0)
    opaque = overlay_frame(image, [mesh], side_view=False, alpha=1.0).astype(float)
    blended = overlay_frame(image, [mesh], side_view=False, alpha=0.5).astype(float)
    inside = _pixel_distance_to((80.0, 60.0)) < 23
    np.testing.assert_allclose(blended[inside], 0.5 * opaque[inside] + 0.5 * image[inside], atol=1.0)


@pytest.mark.parametrize("near", ["flat", "tilted"])
def test_the_nearer_mesh_wins(near):
    """Two overlapping rectangles, shaded differently (one faces the viewer, one is tilted): where
    they overlap, the frame shows the nearer one, whichever is listed first."""
    image = _background()
    flat_z, tilted_z = (10.0, 60.0) if near == "flat" else (60.0, 10.0)
    flat = _square(20, 20, 90, 90, flat_z, flat_z)
    tilted = _square(60, 40, 140, 110, tilted_z - 30, tilted_z + 30)
    both = overlay_frame(image, [flat, tilted], side_view=False, alpha=1.0)
    alone = {name: overlay_frame(image, [mesh], side_view=False, alpha=1.0)
             for name, mesh in (("flat", flat), ("tilted", tilted))}
    overlap = (slice(45, 85), slice(65, 85))
    assert np.abs(alone["flat"][overlap].astype(int) - alone["tilted"][overlap]).max() > 10  # distinguishable
    np.testing.assert_array_equal(both[overlap], alone[near][overlap])
    np.testing.assert_array_equal(both[5:15, 5:15], image[5:15, 5:15])


def test_side_view_panel():
    image = _background()
    # A slab 20 px wide and 80 px deep: narrow from the front, wide from the side.
    slab = trimesh.creation.box(extents=(20.0, 60.0, 80.0))
    vertices = np.asarray(slab.vertices) + np.array([50.0, 60.0, 200.0])
    out = overlay_frame(image, [(vertices, np.asarray(slab.faces))])
    assert out.shape == (SIZE[0], 2 * SIZE[1], 3)
    front = (out[:, :SIZE[1]] != image).any(axis=-1)
    side = (out[:, SIZE[1]:] != np.asarray(VIEW_BACKGROUND, np.uint8)).any(axis=-1)
    width = lambda mask: np.ptp(np.nonzero(mask.any(axis=0))[0]) + 1  # noqa: E731
    height_rows = lambda mask: np.nonzero(mask.any(axis=1))[0]  # noqa: E731
    assert width(front) == pytest.approx(20, abs=1) and width(side) == pytest.approx(80, abs=1)
    np.testing.assert_array_equal(height_rows(side), height_rows(front))  # same height, lined up
    assert np.nonzero(side.any(axis=0))[0].mean() == pytest.approx(SIZE[1] / 2, abs=1)  # centred


def test_side_view_turns_depth_into_x_and_fits_the_panel():
    vertices = np.array([[10.0, 5.0, 0.0], [30.0, 5.0, 100.0], [20.0, 50.0, 50.0]])
    turned = side_view_vertices(vertices, (60, 80))
    # Farther (larger z) is to the right; the image's right (larger x) becomes nearer.
    assert turned[1, 0] > turned[0, 0] and turned[1, 2] < turned[0, 2]
    assert np.ptp(turned[:, 0]) == pytest.approx(80 * 0.9)  # 100 px of depth scaled into the panel
    assert turned[:, 0].mean() == pytest.approx(40.0)


def test_scene_places_people_at_the_depths_their_scales_give():
    """Two copies of one 1.7 m body, one drawn at half the other's pixels per metre: in the scene it
    stands twice as far (Z = f / k), both as tall in metres; in the side view it is to the right."""
    body = np.array([[0.0, -0.85, -0.1], [0.0, 0.85, 0.1], [0.2, 0.0, 0.0]])  # metres, centred
    near_k, far_k = 200.0, 100.0
    near = body * near_k + [40.0, 60.0, 0.0]  # image frame: pixels, depth at its own scale
    far = body * far_k + [120.0, 60.0, 0.0]
    placed = scene_vertices([near, far], [near_k, far_k], SIZE)
    focal = SCENE_FOCAL * max(SIZE)
    assert placed[0][:, 2].mean() == pytest.approx(focal / near_k + body[:, 2].mean())
    assert placed[1][:, 2].mean() == pytest.approx(2 * placed[0][:, 2].mean(), rel=1e-6)
    for p in placed:
        assert np.ptp(p[:, 1]) == pytest.approx(1.7)  # metres: the same height
    side = scene_side_view_vertices(np.concatenate(placed), SIZE)
    assert side[3:, 0].mean() > side[:3, 0].mean()  # farther is to the right
    assert side[:, 0].min() >= SIZE[1] * 0.05 - 1e-6 and side[:, 0].max() <= SIZE[1] * 0.95 + 1e-6
    assert side[:, 1].min() >= SIZE[0] * 0.05 - 1e-6 and side[:, 1].max() <= SIZE[0] * 0.95 + 1e-6
    with pytest.raises(ValueError, match="positive"):
        scene_vertices([near], [0.0], SIZE)
    with pytest.raises(ValueError, match="scales"):
        scene_vertices([near, far], [near_k], SIZE)
    image = _background()
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    meshes = [(np.asarray(mesh.vertices) * k + [x, 60.0, 0.0], np.asarray(mesh.faces))
              for k, x in ((near_k, 40.0), (far_k, 120.0))]
    out = overlay_frame(image, meshes, pixels_per_metre=[near_k, far_k])
    panel = (out[:, SIZE[1]:] != np.asarray(VIEW_BACKGROUND, np.uint8)).any(axis=-1)
    columns = np.nonzero(panel.any(axis=0))[0]
    assert np.ptp(columns) > SIZE[1] * 0.5  # the two spheres apart in depth, not one over the other


def test_no_people_leaves_the_frame_unchanged():
    image = _background()
    out = overlay_frame(image, [])
    np.testing.assert_array_equal(out[:, :SIZE[1]], image)
    assert (out[:, SIZE[1]:] == np.asarray(VIEW_BACKGROUND, np.uint8)).all()
    np.testing.assert_array_equal(overlay_frame(image, [], side_view=False), image)


def test_one_pass_equals_render_mesh_of_the_concatenation():
    image = _background()
    a, b = _sphere((50.0, 60.0, 0.0), 20.0), _sphere((70.0, 60.0, 10.0), 20.0)
    vertices = np.concatenate([a[0], b[0]])
    faces = np.concatenate([a[1], b[1] + len(a[0])])
    np.testing.assert_array_equal(overlay_frame(image, [a, b], side_view=False),
                                  render_mesh(vertices, faces, image=image, alpha=0.85))


def _frames(count, size=(64, 96)):
    rng = np.random.default_rng(1)
    return [rng.integers(0, 256, (*size, 3), dtype=np.uint8) for _ in range(count)]


def _video_frames(path):
    return [frame.image for frame in open_source(path).frames()]


def test_png_writer_round_trip(tmp_path):
    frames = _frames(3)
    with FrameWriter(tmp_path / "frames", fps=10, kind="png") as writer:
        for frame in frames:
            writer.write(frame)
    names = sorted(p.name for p in (tmp_path / "frames").iterdir())
    assert names == ["000000.png", "000001.png", "000002.png"]
    for name, frame in zip(names, frames):
        np.testing.assert_array_equal(cv2.imread(str(tmp_path / "frames" / name)), frame)


def test_mp4_writer_round_trip_and_atomic(tmp_path):
    target = tmp_path / "videos" / "out.mp4"  # the folder is created
    frames = [np.full((64, 96, 3), 20 * i, np.uint8) for i in range(5)]
    writer = FrameWriter(target, fps=12)
    for frame in frames:
        writer.write(frame)
    assert not target.exists()  # nothing at the target until close
    writer.close()
    assert [p.name for p in target.parent.iterdir()] == ["out.mp4"]  # the temporary file moved into place
    decoded = _video_frames(target)
    assert len(decoded) == 5 and all(f.shape == (64, 96, 3) for f in decoded)
    assert [int(np.rint(f.mean())) for f in decoded] == pytest.approx([20 * i for i in range(5)], abs=3)


def test_mp4_writer_on_exception_leaves_nothing(tmp_path):
    target = tmp_path / "out.mp4"
    with pytest.raises(RuntimeError, match="boom"):
        with FrameWriter(target, fps=12) as writer:
            for frame in _frames(2):
                writer.write(frame)
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_mp4_writer_keeps_an_earlier_file_until_close(tmp_path):
    target = tmp_path / "out.mp4"
    target.write_bytes(b"earlier")
    with pytest.raises(RuntimeError):
        with FrameWriter(target, fps=12) as writer:
            writer.write(_frames(1)[0])
            raise RuntimeError("stop")
    assert target.read_bytes() == b"earlier"


def test_png_frames_keep_their_own_sizes(tmp_path):
    frames = [_frames(1, size)[0] for size in ((64, 96), (64, 80), (100, 30))]
    with FrameWriter(tmp_path / "frames", fps=12, kind="png") as writer:
        for frame in frames:
            writer.write(frame)
    assert writer.letterboxed == 0
    for i, frame in enumerate(frames):
        np.testing.assert_array_equal(cv2.imread(str(tmp_path / "frames" / f"{i:06d}.png")), frame)


def test_mp4_letterboxes_other_sizes_into_the_first(tmp_path):
    """The video has the first frame's size; a frame of another size is scaled to fit, aspect kept,
    centred on black bars."""
    target = tmp_path / "out.mp4"
    first = np.full((64, 96, 3), 200, np.uint8)
    tall = np.full((128, 32, 3), 120, np.uint8)  # half the height: scaled by 0.5 to 64 x 16, bars left and right
    with FrameWriter(target, fps=12) as writer:
        writer.write(first)
        writer.write(tall)
    assert writer.letterboxed == 1 and writer.frame_shape == (64, 96, 3)
    decoded = _video_frames(target)
    assert [f.shape for f in decoded] == [(64, 96, 3)] * 2
    second = decoded[1].astype(int)
    assert abs(second[:, 42:54].mean() - 120) < 8  # the picture in the middle columns (40..56)
    assert second[:, :36].mean() < 8 and second[:, 60:].mean() < 8  # black bars


def test_letterbox_keeps_the_aspect_and_centres():
    from fmocap_jax.pipeline.overlay import letterbox

    wide = np.full((10, 40, 3), 255, np.uint8)
    out = letterbox(wide, (40, 40))  # scaled to 40 x 10, bars above and below
    assert out.shape == (40, 40, 3)
    rows = np.nonzero(out[:, :, 0].any(axis=1))[0]
    assert (rows.min(), rows.max()) == (15, 24) and out[15:25].min() == 255
    np.testing.assert_array_equal(letterbox(wide, (10, 40)), wide)  # the same size: unchanged
    assert letterbox(np.zeros((1000, 1, 3), np.uint8), (10, 10)).shape == (10, 10, 3)  # a side stays >= 1 px


def test_writer_argument_errors(tmp_path):
    with pytest.raises(ValueError, match="kind"):
        FrameWriter(tmp_path / "x.avi", fps=10, kind="avi")
    with pytest.raises(ValueError, match="fps"):
        FrameWriter(tmp_path / "x.mp4", fps=0)
    with pytest.raises(ValueError, match="no frames"):
        FrameWriter(tmp_path / "x.mp4", fps=10).close()
    writer = FrameWriter(tmp_path / "frames", fps=10, kind="png")
    with pytest.raises(ValueError, match="uint8"):
        writer.write(np.zeros((8, 8, 3), np.float32))
    writer.close()
    with pytest.raises(ValueError, match="closed"):
        writer.write(np.zeros((8, 8, 3), np.uint8))


# --------------------------------------------------------------------------------------------------
# --render-keypoints: detected keypoints, the detector's skeleton, fitted joints, residuals
# --------------------------------------------------------------------------------------------------

from fmocap_jax.integration.keypoints import MEDIAPIPE_HOLISTIC, OPENPOSE_BODY25_HANDS, KeypointSet  # noqa: E402
from fmocap_jax.pipeline.overlay import (  # noqa: E402
    KEYPOINT_COLORS, draw_keypoints, keypoint_bones, keypoint_sides)

KP_SIZE = (480, 640)  # rings of radius 5, dots of radius 3
SETS = {"openpose": OPENPOSE_BODY25_HANDS, "mediapipe": MEDIAPIPE_HOLISTIC}
ELBOWS = {"openpose": ("LElbow", "RElbow"), "mediapipe": ("left_elbow", "right_elbow")}
SHOULDERS = {"openpose": ("LShoulder", "RShoulder"), "mediapipe": ("left_shoulder", "right_shoulder")}


def _grey(size=KP_SIZE) -> np.ndarray:
    return np.full((*size, 3), 60, np.uint8)


def _person(kset, confident: dict[str, tuple[float, float]], joints: dict[str, tuple[float, float]] = {}):
    """Keypoints (all unconfident but `confident`, placed there) and 127 joints (NaN but those of
    `joints`' keypoints)."""
    keypoints = np.zeros((kset.num_keypoints, 3))
    keypoints[:, :2] = 100.0  # somewhere, unconfident (below the threshold, not unseen: those are drawn hollow)
    keypoints[:, 2] = 0.01
    joints_xy = np.full((127, 2), np.nan)
    for name, xy in confident.items():
        keypoints[kset.keypoint_names.index(name)] = (*xy, 0.9)
    for name, xy in joints.items():
        joints_xy[kset.joint_ids[kset.keypoint_names.index(name)]] = xy
    return keypoints, joints_xy


def _pixel(image, xy):
    """The pixel whose centre is nearest the image-frame point (pixel (i, j) centred at j + 0.5, i + 0.5)."""
    return image[int(np.floor(xy[1])), int(np.floor(xy[0]))].astype(int)


@pytest.mark.parametrize("name", SETS)
def test_draw_keypoints_dots_rings_residuals_and_bones(name):
    kset = SETS[name]
    left, right = ELBOWS[name]
    shoulder = SHOULDERS[name][0]
    kp = {left: (200.5, 150.5), right: (420.5, 150.5), shoulder: (200.5, 60.5)}
    joint = {left: (240.5, 150.5), right: (420.5, 190.5)}  # the fit 40 px off each elbow
    keypoints, joints_xy = _person(kset, kp, joint)
    image = _grey()
    out = draw_keypoints(image, keypoints, joints_xy, kset)
    assert out.shape == image.shape and out.dtype == np.uint8
    np.testing.assert_array_equal(image, _grey())  # the input is not modified
    warm, cool = KEYPOINT_COLORS[("body", "left")], KEYPOINT_COLORS[("body", "right")]
    # Detected keypoints: filled dots of their side's colour, left warm and right cool.
    np.testing.assert_array_equal(_pixel(out, kp[left]), warm)
    np.testing.assert_array_equal(_pixel(out, kp[right]), cool)
    np.testing.assert_array_equal(_pixel(out, (kp[left][0] + 1, kp[left][1])), warm)  # filled, not a point
    assert warm[2] > warm[0] and cool[0] > cool[2]  # warm: more red than blue; cool: the reverse
    # Fitted joints: hollow rings (radius 5 here) of the keypoint's colour around the joint.
    for name_, colour in ((left, warm), (right, cool)):
        jx, jy = joint[name_]
        np.testing.assert_array_equal(_pixel(out, (jx, jy)), 60)  # hollow
        rows, cols = np.mgrid[:KP_SIZE[0], :KP_SIZE[1]]
        distance = np.hypot(cols + 0.5 - jx, rows + 0.5 - jy)
        ring = (distance > 4.5) & (distance < 5.5)
        near_colour = (np.abs(out.astype(int) - colour).max(axis=2) < 40)
        assert near_colour[ring].mean() > 0.6
        assert not (out[(distance < 3)] != 60).any()  # nothing inside the ring
    # Residuals: a thin line from each ring to its dot (here horizontal and vertical).
    for x in range(208, 234):
        assert (_pixel(out, (x + 0.5, 150.5)) != 60).any(), x
    for y in range(157, 183):
        assert (_pixel(out, (420.5, y + 0.5)) != 60).any(), y
    # The detector's skeleton: shoulder to elbow (both confident) of the left side's colour.
    np.testing.assert_array_equal(_pixel(out, (200.5, 105.5)), warm)
    # Nothing else: far from every mark the image is untouched.
    changed = (out != image).any(axis=2)
    rows, cols = np.nonzero(changed)
    assert cols.min() >= 190 and cols.max() <= 432 and rows.min() >= 50 and rows.max() <= 200
    assert not changed[:, 260:405].any()  # between the two elbows' marks


@pytest.mark.parametrize("name", SETS)
def test_unseen_keypoints_are_drawn_hollow(name):
    """Confidence 0 with a position (the detector's unseen mark): a hollow dot, no bone, no ring;
    confidence 0 at the origin (OpenPose's "not detected"): nothing."""
    kset = SETS[name]
    left, _ = ELBOWS[name]
    shoulder = SHOULDERS[name][0]
    keypoints, joints_xy = _person(kset, {left: (200.5, 150.5), shoulder: (200.5, 60.5)},
                                   {left: (240.5, 150.5), shoulder: (240.5, 60.5)})
    keypoints[:, 2] = 0.0
    keypoints[:, :2] = 0.0
    keypoints[kset.keypoint_names.index(shoulder)] = (200.5, 60.5, 0.9)
    keypoints[kset.keypoint_names.index(left), :2] = (200.5, 150.5)  # placed, unseen
    image = _grey()
    out = draw_keypoints(image, keypoints, joints_xy, kset)
    warm = KEYPOINT_COLORS[("body", "left")]
    np.testing.assert_array_equal(_pixel(out, (200.5, 150.5)), 60)  # hollow: the centre untouched
    rows, cols = np.mgrid[:KP_SIZE[0], :KP_SIZE[1]]
    distance = np.hypot(cols + 0.5 - 200.5, rows + 0.5 - 150.5)
    near_colour = np.abs(out.astype(int) - warm).max(axis=2) < 40
    assert near_colour[(distance > 2.5) & (distance < 3.5)].mean() > 0.5  # its outline, of its colour
    assert not (out[130:170, 230:252] != 60).any()  # no ring at the unseen elbow's fitted joint (240, 150)
    changed = (out != image).any(axis=2)
    assert not changed[75:140].any()  # no bone from the shoulder to the unseen elbow
    assert not changed[:5, :5].any()  # the origin's keypoints: nothing


@pytest.mark.parametrize("name", SETS)
def test_low_confidence_keypoints_are_not_drawn(name):
    kset = SETS[name]
    left, _ = ELBOWS[name]
    shoulder = SHOULDERS[name][0]
    keypoints, joints_xy = _person(kset, {left: (200.5, 150.5), shoulder: (200.5, 60.5)},
                                   {left: (240.5, 150.5), shoulder: (240.5, 60.5)})
    image = _grey()
    keypoints[:, 2] = 0.05  # all below the default threshold
    np.testing.assert_array_equal(draw_keypoints(image, keypoints, joints_xy, kset), image)
    keypoints[kset.keypoint_names.index(shoulder), 2] = 0.9  # the shoulder only: no bone, no elbow marks
    out = draw_keypoints(image, keypoints, joints_xy, kset)
    changed = (out != image).any(axis=2)
    assert changed[50:72, 190:252].any() and changed.sum() == changed[50:72, 190:252].sum()
    # A lower threshold draws the elbow too.
    assert (draw_keypoints(image, keypoints, joints_xy, kset, min_confidence=0.01) != out).any()


@pytest.mark.parametrize("name", SETS)
def test_nan_keypoints_and_joints_are_skipped(name):
    kset = SETS[name]
    left, right = ELBOWS[name]
    shoulder = SHOULDERS[name][0]
    keypoints, joints_xy = _person(kset, {left: (200.5, 150.5), right: (420.5, 150.5), shoulder: (200.5, 60.5)})
    keypoints[kset.keypoint_names.index(shoulder), 0] = np.nan  # no shoulder dot, no bone
    keypoints[kset.keypoint_names.index(right), 2] = np.nan  # no right elbow
    keypoints[0, :2] = np.inf
    keypoints[0, 2] = 1.0
    image = _grey()
    out = draw_keypoints(image, keypoints, joints_xy, kset)  # every joint NaN: no rings, no residuals
    changed = (out != image).any(axis=2)
    assert changed.any() and changed.sum() == changed[145:157, 195:207].sum()  # the left elbow's dot alone
    out = draw_keypoints(image, np.full_like(keypoints, np.nan), np.full((127, 3), np.nan), kset)
    np.testing.assert_array_equal(out, image)


@pytest.mark.parametrize("name", SETS)
def test_every_keypoint_gets_its_part_and_side_colour(name):
    """Keypoints on a grid 30 px apart (no fitted joints): each keypoint's pixel has its colour,
    hands included; the hands' colours differ from the arms'."""
    kset = SETS[name]
    k = kset.num_keypoints
    grid = np.stack([30.5 + 30 * (np.arange(k) % 20), 30.5 + 30 * (np.arange(k) // 20)], axis=1)
    keypoints = np.concatenate([grid, np.ones((k, 1))], axis=1)
    out = draw_keypoints(_grey(), keypoints, np.full((127, 2), np.nan), kset)
    sides = keypoint_sides(kset)
    for i in range(k):
        part = ("body", "left_hand", "right_hand")[kset.parts[i]]
        np.testing.assert_array_equal(_pixel(out, grid[i]), KEYPOINT_COLORS[(part, sides[i])], err_msg=kset.keypoint_names[i])
    assert len(set(KEYPOINT_COLORS.values())) == len(KEYPOINT_COLORS)


def test_sizes_scale_with_the_image():
    kset = OPENPOSE_BODY25_HANDS
    counts = []
    for scale in (1, 3):
        keypoints, joints_xy = _person(kset, {"LElbow": (100.0 * scale, 80.0 * scale)},
                                       {"LElbow": (140.0 * scale, 80.0 * scale)})
        image = _grey((240 * scale, 320 * scale))
        out = draw_keypoints(image, keypoints, joints_xy, kset)
        assert out.shape == image.shape
        counts.append((out != image).any(axis=2).sum())
    assert counts[1] > 4 * counts[0]


def test_draw_keypoints_argument_errors():
    kset = OPENPOSE_BODY25_HANDS
    keypoints, joints_xy = _person(kset, {})
    with pytest.raises(ValueError, match="uint8"):
        draw_keypoints(np.zeros((8, 8, 3), np.float32), keypoints, joints_xy, kset)
    with pytest.raises(ValueError, match="keypoints must be"):
        draw_keypoints(_grey(), keypoints[:10], joints_xy, kset)
    with pytest.raises(ValueError, match="joints_xy"):
        draw_keypoints(_grey(), keypoints, joints_xy[:50], kset)
    with pytest.raises(ValueError, match="keypoint_set"):
        overlay_frame(_grey(), [], keypoints=[(keypoints, joints_xy)])


def test_overlay_frame_draws_keypoints_on_the_frame_not_the_side_view():
    image = _background()
    mesh = _sphere((80.0, 60.0, 0.0), 25.0)
    kset = MEDIAPIPE_HOLISTIC
    # A keypoint at the frame's right edge: its dot must not spill into the side view.
    keypoints, joints_xy = _person(kset, {"left_elbow": (158.0, 60.0), "left_wrist": (80.5, 60.5)},
                                   {"left_elbow": (150.0, 60.0), "left_wrist": (85.0, 64.0)})
    plain = overlay_frame(image, [mesh])
    marked = overlay_frame(image, [mesh], keypoints=[(keypoints, joints_xy)], keypoint_set=kset)
    assert marked.shape == plain.shape == (SIZE[0], 2 * SIZE[1], 3)
    np.testing.assert_array_equal(marked[:, SIZE[1]:], plain[:, SIZE[1]:])  # the side view is untouched
    np.testing.assert_array_equal(_pixel(marked, (80.5, 60.5)), KEYPOINT_COLORS[("body", "left")])  # over the mesh
    np.testing.assert_array_equal(marked[:, :SIZE[1]], draw_keypoints(plain[:, :SIZE[1]], keypoints, joints_xy, kset))
    np.testing.assert_array_equal(overlay_frame(image, [mesh], keypoints=[], keypoint_set=kset), plain)


def test_keypoint_bones_and_sides():
    for kset, bones in ((OPENPOSE_BODY25_HANDS, 24 + 40), (MEDIAPIPE_HOLISTIC, 35 + 40)):
        pairs = keypoint_bones(kset)
        assert len(pairs) == len(set(pairs)) == bones
        assert all(0 <= a < kset.num_keypoints and 0 <= b < kset.num_keypoints and a != b for a, b in pairs)
        for a, b in pairs:
            assert kset.parts[a] == kset.parts[b]  # no bone joins a hand to the body
        touched = {k for pair in pairs for k in pair}
        assert touched == set(range(kset.num_keypoints))  # every keypoint is on the skeleton
    names = OPENPOSE_BODY25_HANDS.keypoint_names
    sides = dict(zip(names, keypoint_sides(OPENPOSE_BODY25_HANDS)))
    assert (sides["LShoulder"], sides["RHip"], sides["Nose"], sides["MidHip"]) == ("left", "right", "centre", "centre")
    assert sides["LBigToe"] == "left" and sides["hand_right_wrist"] == "right" and sides["hand_left_pinky4"] == "left"
    sides = dict(zip(MEDIAPIPE_HOLISTIC.keypoint_names, keypoint_sides(MEDIAPIPE_HOLISTIC)))
    assert (sides["left_eye"], sides["right_heel"], sides["nose"]) == ("left", "right", "centre")
    # Another set: bones from the SMPL-X tree (each joint to its nearest ancestor with a keypoint).
    from fmocap_jax.body import skeleton

    j = {n: i for i, n in enumerate(skeleton.JOINT_NAMES)}
    custom = KeypointSet("custom", ("hip", "knee", "ankle", "neck", "wrist"),
                         (j["pelvis"], j["left_knee"], j["left_ankle"], j["neck"], j["left_wrist"]),
                         (0, 0, 0, 0, 0), (1.0,) * 5)
    assert set(keypoint_bones(custom)) == {(0, 1), (1, 2), (0, 3), (0, 4)}  # the collar's parent is spine3
