"""`viewer.quick_overlay` (the live panel's drawing) against `pipeline.overlay.overlay_frame`, the
z-buffered renderer it approximates."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from fmocap_jax.body.body_model import load_smplx  # noqa: E402
from fmocap_jax.pipeline.overlay import overlay_frame  # noqa: E402
from fmocap_jax.viewer.quick_overlay import quick_overlay  # noqa: E402
from fmocap_jax.viewer.scene import track_colour  # noqa: E402


@pytest.fixture(scope="module")
def body():
    model = load_smplx(None)
    template = np.asarray(model.v_template, np.float64)
    return template, np.asarray(model.faces, np.int32)


def _placed(template, height_px, centre_xy, depth=500.0):
    """The template in the image frame (y down), `height_px` tall, centred at `centre_xy`."""
    span = np.ptp(template[:, 1])
    v = template * np.array([1.0, -1.0, 1.0]) * (height_px / span)
    v -= v.mean(axis=0)
    return v + np.array([*centre_xy, depth])


def _drawn(out, image):
    return (out != image).any(axis=2)


@pytest.mark.parametrize("height_px, size", [(380, (480, 640)), (240, (300, 400)), (90, (300, 400))])
def test_the_silhouette_matches_the_z_buffered_overlay(body, height_px, size):
    template, faces = body
    image = np.full((*size, 3), 90, np.uint8)
    v = _placed(template, height_px, (size[1] / 2, size[0] / 2))
    quick = _drawn(quick_overlay(image, [(0, v)], faces), image)
    exact = _drawn(overlay_frame(image, [(v, faces)], side_view=False), image)
    assert exact.sum() > 1000 * (height_px / 380) ** 2
    missing = (exact & ~quick).sum() / exact.sum()
    assert missing < 0.005, missing  # no holes
    grown = cv2.dilate(exact.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    extra = (quick & ~grown).sum() / exact.sum()
    assert extra < 0.005, extra  # at most a pixel wider


def test_shaded_in_the_track_colour_and_the_input_untouched(body):
    template, faces = body
    image = np.full((300, 400, 3), 90, np.uint8)
    kept = image.copy()
    out = quick_overlay(image, [(2, _placed(template, 240, (200, 150)))], faces, alpha=1.0)
    assert np.array_equal(image, kept)
    pixels = out[_drawn(out, image)].astype(np.float64)  # BGR
    r, g, b = track_colour(2)
    direction = np.array([b, g, r], np.float64) / np.linalg.norm([b, g, r])
    cosine = pixels @ direction / np.linalg.norm(pixels, axis=1)
    assert cosine.min() > 0.99  # every drawn pixel is a shade of the track's colour
    assert len(np.unique(pixels[:, 0])) >= 4  # lit and shaded faces differ


def test_the_nearer_person_is_drawn_over_the_farther(body):
    template, faces = body
    image = np.full((300, 400, 3), 90, np.uint8)
    far = _placed(template, 240, (180, 150), depth=900.0)
    near = _placed(template, 240, (220, 150), depth=300.0)
    for people in ([(0, far), (1, near)], [(1, near), (0, far)]):  # the order given does not matter
        out = quick_overlay(image, people, faces, alpha=1.0)
        alone = _drawn(quick_overlay(image, [(1, near)], faces), image)
        both = alone & _drawn(quick_overlay(image, [(0, far)], faces), image)
        pixels = out[both].astype(np.float64)
        colours = {t: np.array(track_colour(t)[::-1], np.float64) for t in (0, 1)}
        nearer = [np.argmax([pixels[i] @ colours[t] / np.linalg.norm(colours[t]) / np.linalg.norm(pixels[i])
                             for t in (0, 1)]) for i in range(0, len(pixels), 7)]
        assert np.mean(np.array(nearer) == 1) > 0.97


def test_nothing_to_draw(body):
    template, faces = body
    image = np.full((60, 80, 3), 90, np.uint8)
    assert np.array_equal(quick_overlay(image, [], faces), image)
    outside = _placed(template, 50, (400.0, 300.0))  # wholly off the frame
    assert np.array_equal(quick_overlay(image, [(0, outside)], faces), image)
