"""Activity clips (``workers.clips``): the crane's crop per frame, sampling, keypoint heat maps."""

from __future__ import annotations

import numpy as np
import pytest

from workers.clips import (
    CLIP_FRAMES,
    CLIP_SIZE,
    MIN_BOX_PX,
    PAD_VALUE,
    SIDE_FACTOR,
    STORED_SIDE_FACTOR,
    STORED_SIZE,
    centre_window,
    crop,
    crop_window,
    keypoint_heatmap,
    sample_positions,
)


def test_the_window_is_a_square_around_the_box_of_twice_its_longer_side() -> None:
    window = crop_window((100.0, 200.0, 140.0, 260.0))
    assert (window.cx, window.cy) == (120.0, 230.0)
    assert window.side == pytest.approx(60.0 * SIDE_FACTOR)


def test_a_far_crane_s_tiny_box_still_gets_a_window_of_the_minimum_size() -> None:
    window = crop_window((300.0, 100.0, 306.0, 110.0))
    assert window.side == pytest.approx(MIN_BOX_PX * SIDE_FACTOR)


def test_a_box_with_its_corners_swapped_is_refused() -> None:
    with pytest.raises(ValueError, match="not a box"):
        crop_window((10.0, 10.0, 5.0, 20.0))


def test_the_crop_shows_the_window_resampled_and_grey_outside_the_image() -> None:
    image = np.zeros((100, 100, 3), dtype=np.uint8)
    image[40:60, 40:60] = 255  # a white square in the middle
    window = crop_window((40.0, 40.0, 60.0, 60.0), side_factor=2.0)  # 40 px around it
    out = crop(image, window, 80)
    assert out.shape == (80, 80, 3)
    assert out.dtype == np.uint8
    assert (out[25:55, 25:55] == 255).all()  # the square fills the middle half
    assert (out[:15, :15] == 0).all()
    corner = crop(image, crop_window((0.0, 0.0, 20.0, 20.0), side_factor=2.0), 40)
    assert (corner[:9, :9] == PAD_VALUE).all()  # the 10 px left of and above the image


def test_points_map_into_the_crop_s_pixels() -> None:
    window = crop_window((40.0, 40.0, 60.0, 60.0), side_factor=2.0)
    points = window.to_crop(np.array([[50.0, 50.0], [30.0, 30.0]]), 80)
    np.testing.assert_allclose(points, [[40.0, 40.0], [0.0, 0.0]])


def test_the_inference_window_is_the_centre_of_the_stored_crop_at_the_same_scale() -> None:
    image = np.random.default_rng(0).integers(0, 255, (200, 200, 3), dtype=np.uint8)
    box = (80.0, 90.0, 110.0, 130.0)
    stored = crop(image, crop_window(box, STORED_SIDE_FACTOR), STORED_SIZE)
    direct = crop(image, crop_window(box, SIDE_FACTOR), CLIP_SIZE)
    difference = np.abs(centre_window(stored).astype(int) - direct.astype(int))
    assert np.median(difference) <= 2  # the same pixels, up to resampling


def test_sampling_spreads_the_frames_evenly_and_repeats_a_short_interval() -> None:
    np.testing.assert_array_equal(sample_positions(31, 16), np.arange(0, 32, 2))
    short = sample_positions(5, CLIP_FRAMES)
    assert len(short) == CLIP_FRAMES
    assert short[0] == 0
    assert short[-1] == 4
    assert set(short.tolist()) == {0, 1, 2, 3, 4}
    with pytest.raises(ValueError, match="at least one frame"):
        sample_positions(0)


def test_the_heat_map_peaks_at_each_keypoint_and_ignores_unlabelled_ones() -> None:
    keypoints = np.zeros((2, 3, 3))
    keypoints[0] = [[10.0, 20.0, 2], [40.5, 40.5, 1], [0.0, 0.0, 0]]
    maps = keypoint_heatmap(keypoints, size=64)
    assert maps.shape == (2, 64, 64)
    assert maps.max() <= 1.0
    assert maps[0, 19, 9] > 0.9
    assert maps[0, 40, 40] > 0.9
    assert maps[0, 0, 0] < 1e-6  # the unlabelled slot drew nothing
    assert maps[1].max() == 0.0  # a frame without keypoints is empty
