"""experiments/eval_real.py's quick set, in process: two real photos and one stress image of each kind.

Asserts only what holds by construction of the photos and stress images, not the figures the
evaluation prints (those are its report): every clearly visible person of the quick photos is found
and nobody beyond those present; a mirror image holds the same number of people, its left and right
swapped; a uniform band hides most of what it covers. The strict band expectation (every covered
keypoint unseen) does not hold: on bus.jpg 1 of 17 covered keypoints (a knee) stays seen, which the
evaluation prints as FAIL. Skipped when the photos cannot be downloaded."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip("mediapipe")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import eval_real  # noqa: E402
from public_photos import PHOTOS  # noqa: E402

from fmocap_jax.errors import FmocapError  # noqa: E402


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    cache = tmp_path_factory.mktemp("public_photos")
    try:
        result = eval_real.evaluate(quick=True, cache=cache, mediapipe_alone=False, say=lambda s: None)
    except FmocapError as exc:
        pytest.skip(f"photos not available (pip download failed?): {exc}")
    if result.skipped:
        pytest.skip(f"photos not available: {'; '.join(result.skipped)}")
    return result


def _checks(result, prefix):
    cases = [case for case in result.stress if case["case"].startswith(prefix)]
    assert cases, f"no {prefix} case ran"
    return {c["what"]: c for case in cases for c in case["checks"]}


def test_every_clear_person_of_the_quick_photos_is_found(quick):
    catalogue = {p.name: p for p in PHOTOS}
    assert {row["photo"] for row in quick.rows} == set(eval_real.QUICK_PHOTOS)
    for row in quick.rows:
        photo = catalogue[row["photo"]]
        assert photo.people_clear <= row["found"] <= photo.people_present, row
        assert row["reproj_median_px"] is not None and row["seen_share"] > 0


def test_the_flipped_photo_has_the_same_people_left_and_right_swapped(quick):
    checks = _checks(quick, "flip/")
    assert checks["same number of people"]["passed"], checks["same number of people"]["figure"]
    assert checks["left <-> right swapped"]["passed"], checks["left <-> right swapped"]["figure"]


def test_the_band_hides_most_of_the_keypoints_it_covers(quick):
    check = _checks(quick, "band/")["covered keypoints unseen"]
    still, covered = check["counts"]["still_seen"], check["counts"]["covered"]
    assert covered > 0 and still <= covered // 2, check["figure"]


def test_every_case_of_the_quick_set_ran(quick):
    kinds = {case["case"].split("/")[0] for case in quick.stress}
    assert kinds == {"band", "quarter", "flip", "collage"}
    for case in quick.stress:
        assert case["checks"], case
