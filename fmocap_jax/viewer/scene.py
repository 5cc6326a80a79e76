"""People's meshes in the page's 3D scene, one colour per track.

Coordinates: the pipeline's meshes come in the image frame (`geometry/render.py`: x right, y down,
pixels; z depth in pixels, larger = farther), which places every person of a frame where the camera
sees them, in one consistent 3D space (weak perspective: depth up to one scale). The scene takes them
divided by the image height, turned to viser's z-up world: scene x = image x, scene y = depth (away
from the camera), scene z = up (minus image y). So a frame's people stand on the scene's x-y plane
as they stand in the picture, and `look_from_the_camera` puts the page's view where the camera was.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["TRACK_COLOURS", "PeopleLayer", "image_frame_to_scene", "look_from_the_camera", "track_colour"]

TRACK_COLOURS = ((230, 120, 60), (70, 140, 230), (90, 180, 90), (200, 80, 170), (220, 190, 60),
                 (60, 190, 190), (150, 100, 220), (160, 160, 160))
"""RGB, one per track id (cycled)."""


def track_colour(track_id: int | None) -> tuple[int, int, int]:
    """The colour of a track (`TRACK_COLOURS`, cycled); grey for None (not yet in a track)."""
    return TRACK_COLOURS[-1] if track_id is None else TRACK_COLOURS[int(track_id) % (len(TRACK_COLOURS) - 1)]


def image_frame_to_scene(vertices: np.ndarray, image_height: float) -> np.ndarray:
    """(V, 3) image-frame vertices (pixels, y down, z depth) -> (V, 3) float32 scene points (module
    docstring): `(x, z, -y) / image_height`."""
    v = np.asarray(vertices, np.float64) / float(image_height)
    return np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1).astype(np.float32)


def look_from_the_camera(server, image_size: tuple[int, int], distance: float = 2.0) -> None:
    """Every page's first view (and its "Reset View"), a viser server's `initial_camera`: at the
    image's centre from in front, as the capture camera saw it, the field of view just holding the
    image's height. `image_size` is (H, W); `distance` in image heights."""
    height, width = image_size
    centre = np.array([0.5 * width / height, 0.0, -0.5])
    camera = server.initial_camera
    camera.position = tuple(centre + np.array([0.0, -distance, 0.0]))
    camera.look_at = tuple(centre)
    camera.up = (0.0, 0.0, 1.0)
    camera.fov = float(2.0 * np.arctan(0.6 / distance))  # radians, vertical


class PeopleLayer:
    """The meshes of the people shown now, under one scene node (`/people/track_<id>`).

    `show` replaces what is shown with the given people: a person's mesh node is re-sent each time
    (viser replaces a node of the same name), and nodes of people no longer given are removed.
    """

    def __init__(self, server, root: str = "/people"):
        self._server = server
        self._root = root
        self._shown: dict[str, object] = {}

    def show(self, people: Iterable[tuple[int | None, np.ndarray, np.ndarray]], image_height: float) -> None:
        """`people`: `(track id or None, (V, 3) image-frame vertices, (F, 3) faces)` each."""
        names = set()
        for slot, (track_id, vertices, faces) in enumerate(people):
            name = f"{self._root}/track_{track_id}" if track_id is not None else f"{self._root}/person_{slot}"
            names.add(name)
            self._shown[name] = self._server.scene.add_mesh_simple(
                name, image_frame_to_scene(vertices, image_height), np.asarray(faces, np.uint32),
                color=track_colour(track_id), side="double")
        for name in set(self._shown) - names:
            self._shown.pop(name).remove()

    def clear(self) -> None:
        self.show((), 1.0)
