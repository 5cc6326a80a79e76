"""Headless Chromium for the browser tests (`fmocap live`, `fmocap view`): screenshots of a page.

Debian's `chromium` package (`make test` installs it where apt can); a test that needs it calls
`require_chromium()`, which skips with the reason where it is missing. WebGL runs in software
(SwiftShader), so the 3D view renders without a GPU or a display.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")


def require_chromium() -> str:
    """The Chromium executable, or skip the test (with the reason)."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("headless Chromium is not installed (Debian: apt-get install chromium)")


def screenshot(url: str, path: Path, *, size: tuple[int, int] = (1200, 800), wait_ms: int = 15000,
               timeout_s: float = 120.0, until=None, attempts: int = 3) -> np.ndarray:
    """Open `url` in headless Chromium, let it run `wait_ms` of (virtual) time, save the page as PNG
    at `path` and return it as an (H, W, 3) uint8 BGR image. With `until` (image -> bool), shoot
    again (up to `attempts` times) while it is false: on a loaded machine the page's scene can arrive
    over its websocket after Chromium's virtual time ran out (seen with a full suite beside it)."""
    for _ in range(attempts - 1 if until is not None else 0):
        image = _shoot(url, path, size, wait_ms, timeout_s)
        if until(image):
            return image
    return _shoot(url, path, size, wait_ms, timeout_s)


def _shoot(url: str, path: Path, size: tuple[int, int], wait_ms: int, timeout_s: float) -> np.ndarray:
    import cv2

    chromium = require_chromium()
    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="fmocap_chromium_") as profile:
        subprocess.run([chromium, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                        "--use-angle=swiftshader", "--enable-unsafe-swiftshader", f"--user-data-dir={profile}",
                        f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={wait_ms}",
                        f"--screenshot={path}", url],
                       check=True, capture_output=True, timeout=timeout_s)
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None, f"Chromium wrote no screenshot of {url}"
    return image


def hue_pixels(image_bgr: np.ndarray, rgb: tuple[int, int, int], hue_tol: int = 6) -> np.ndarray:
    """Mask of the pixels of `rgb`'s hue (shaded: any brightness above dark, saturated): a mesh in its
    track's colour as WebGL lights it."""
    import cv2

    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV).astype(np.int32)
    target = int(cv2.cvtColor(np.uint8([[rgb[::-1]]]), cv2.COLOR_BGR2HSV)[0, 0, 0])
    hue_diff = np.abs(hsv[..., 0] - target)
    hue_diff = np.minimum(hue_diff, 180 - hue_diff)
    return (hue_diff <= hue_tol) & (hsv[..., 1] > 90) & (hsv[..., 2] > 60)
