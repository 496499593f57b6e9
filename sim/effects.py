"""What a plant's CCTV does to a clean render: the twin's seeded realism knobs (issue 3, item 3).

``Realism`` holds every knob with a default; ``Realism.clean()`` turns them all off. A
``CameraEffects`` applies them to one camera's frames, in the order light meets the sensor:
camera vibration (a sub-pixel shift of the whole image, returned so the 2-D ground truth
shifts with it), lighting drift (slow) and flicker (fast), smoke and steam drifting through
(two moving smooth noise fields, denser near the furnace doors and the press), glare from hot
metal (a blurred bright-pass added back), sensor noise (Gaussian read noise plus shot noise
that grows with brightness) and JPEG compression artefacts. Faults are windows in seconds from
the start of the run: a dropout (no signal: the frame is black) and a frozen camera (the last
good frame repeats). Partial occlusion is geometry (hanging chains in front of the lens, see
``sim.render``), so the depth test marks the keypoints it hides.

Randomness is a pure function of (seed, camera, instant): any frame can be reproduced alone,
and the same seed gives the same frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal, cast

import cv2
import numpy as np
from numpy.typing import NDArray

FrameStatus = Literal["ok", "dropped", "frozen"]
Window = tuple[float, float]
Vec3 = tuple[float, float, float]
Image = NDArray[np.uint8]
SMOKE_BGR = (128, 134, 140)


@dataclass(frozen=True)
class Realism:
    sensor_noise_sigma: float = 2.5
    """Read noise, grey levels (standard deviation)."""
    shot_noise: float = 0.04
    """Shot noise: variance added per grey level of signal."""
    jpeg_quality: int | None = 80
    """Camera-side JPEG round trip (1..100); None skips it."""
    flicker: float = 0.015
    """Fast brightness jitter from frame to frame (relative standard deviation)."""
    drift: float = 0.08
    """Slow brightness drift amplitude (relative), over ``drift_period_s``."""
    drift_period_s: float = 1800.0
    glare: float = 0.9
    """Strength of the bloom around hot metal and lamps (0 off)."""
    smoke_density: float = 0.25
    """Peak opacity of smoke and steam (0 off, 1 opaque)."""
    vibration_px: float = 0.4
    """Camera shake per frame, pixels (standard deviation per axis, clipped at 3 sigma)."""
    occlusion: float = 0.3
    """Hanging chains in front of each camera: 0 none, 1 four of them."""
    occluders: Sequence[tuple[Vec3, Vec3]] = ()
    """Static boxes (lowest corner, highest corner, mm) between cameras and cranes."""
    dropouts: Sequence[Window] = ()
    """(start_s, end_s) windows from the start of the run when the camera sends nothing."""
    frozen: Sequence[Window] = ()
    """(start_s, end_s) windows when the camera repeats its last good frame."""

    @classmethod
    def clean(cls) -> Realism:
        """No effects at all: the render as the geometry makes it."""
        return cls(0.0, 0.0, None, 0.0, 0.0, 1800.0, 0.0, 0.0, 0.0, 0.0)

    def without_faults(self) -> Realism:
        return replace(self, dropouts=(), frozen=())

    def status(self, elapsed_s: float) -> FrameStatus:
        """What the camera sends at ``elapsed_s``: a dropout beats a freeze."""
        if any(start <= elapsed_s < end for start, end in self.dropouts):
            return "dropped"
        if any(start <= elapsed_s < end for start, end in self.frozen):
            return "frozen"
        return "ok"


def frame_rng(seed: int, camera_index: int, elapsed_s: float) -> np.random.Generator:
    """The random stream of one camera's frame at one instant (millisecond resolution)."""
    ms = round(elapsed_s * 1000)
    return np.random.default_rng([seed, camera_index, int(ms < 0), abs(ms)])


class CameraEffects:
    """The realism of one camera: precomputed noise tiles and smoke fields, applied per frame."""

    def __init__(
        self,
        realism: Realism,
        width_px: int,
        height_px: int,
        seed: int,
        camera_index: int,
        hot_spots_px: Sequence[tuple[float, float]] = (),
    ) -> None:
        self.realism = realism
        self.width, self.height = width_px, height_px
        self.seed, self.camera_index = seed, camera_index
        rng = np.random.default_rng([seed, camera_index, 2**32])
        self._noise_tiles = [
            rng.standard_normal((height_px + 16, width_px + 16, 3)).astype(np.float32)
            for _ in range(2)
        ]
        levels = np.arange(256, dtype=np.float64)
        variance = realism.sensor_noise_sigma**2 + realism.shot_noise * levels
        self._noise_std = np.sqrt(variance).astype(np.float32)
        small = (max(8, height_px // 4), max(8, width_px // 4))
        self._smoke_fields = [_periodic_noise(rng, small, scale) for scale in (9.0, 4.0)]
        self._smoke_velocity = [rng.uniform(-1, 1, 2) * speed for speed in (0.6, 1.3)]
        self._smoke_weight = _smoke_weight(small, (width_px, height_px), hot_spots_px)
        self._smoke_bgr = np.array(SMOKE_BGR, dtype=np.float32)
        self._drift_phase = float(rng.uniform(0, 2 * np.pi))

    def vibration(self, rng: np.random.Generator) -> tuple[float, float]:
        """This frame's image shift (dx, dy) in pixels."""
        sigma = self.realism.vibration_px
        if sigma <= 0:
            return (0.0, 0.0)
        dx, dy = np.clip(rng.normal(0.0, sigma, 2), -3 * sigma, 3 * sigma)
        return (float(dx), float(dy))

    def apply(
        self,
        image: NDArray[np.uint8],
        elapsed_s: float,
        rng: np.random.Generator,
        offset_px: tuple[float, float],
    ) -> NDArray[np.uint8]:
        """The frame as the camera sends it (``image`` is not modified)."""
        r = self.realism
        out: Any = image
        if offset_px != (0.0, 0.0):
            shift = np.array([[1, 0, offset_px[0]], [0, 1, offset_px[1]]], np.float32)
            size = (self.width, self.height)
            out = cv2.warpAffine(out, shift, size, borderMode=cv2.BORDER_REPLICATE)
        gain = 1.0 + r.drift * np.sin(2 * np.pi * elapsed_s / r.drift_period_s + self._drift_phase)
        gain += r.flicker * float(rng.standard_normal())
        if gain != 1.0 or r.smoke_density > 0 or r.glare > 0:
            out = self._light_smoke_glare(out, elapsed_s, max(gain, 0.0))
        if r.sensor_noise_sigma > 0 or r.shot_noise > 0:
            tile = self._noise_tiles[int(rng.integers(len(self._noise_tiles)))]
            ox, oy = (int(v) for v in rng.integers(0, 16, 2))
            noise = tile[oy : oy + self.height, ox : ox + self.width]
            std = cv2.LUT(out, self._noise_std)
            out = cv2.add(out, cv2.multiply(std, noise), dtype=cv2.CV_8U)
        if r.jpeg_quality is not None:
            ok, data = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, r.jpeg_quality])
            if ok:
                out = cv2.imdecode(data, cv2.IMREAD_COLOR)
        if out is image:
            out = image.copy()
        return cast(Image, out)

    def _light_smoke_glare(
        self, image: NDArray[np.uint8], elapsed_s: float, gain: float
    ) -> NDArray[np.uint8]:
        """image * gain * (1 - smoke alpha) + smoke colour * alpha + glare, in one pass.

        Smoke alpha and the glare's bloom are smooth, so both are made at quarter resolution
        and only their upsampled sum touches every pixel.
        """
        r = self.realism
        h, w = self._smoke_weight.shape
        size = (self.width, self.height)
        added = np.zeros((h, w, 3), np.float32)
        keep = np.full((h, w), gain, np.float32)
        if r.smoke_density > 0:
            density = np.zeros((h, w), np.float32)
            for field, velocity in zip(self._smoke_fields, self._smoke_velocity, strict=True):
                ph, pw = field.shape[0] // 2, field.shape[1] // 2
                oy = int(elapsed_s * velocity[1]) % ph
                ox = int(elapsed_s * velocity[0]) % pw
                density += field[oy : oy + h, ox : ox + w]
            alpha = np.clip((density - 0.8) * 1.6, 0.0, 1.0) * self._smoke_weight
            alpha *= min(r.smoke_density, 1.0)
            keep *= 1.0 - alpha
            added += alpha[:, :, None] * (self._smoke_bgr * gain)
        if r.glare > 0:
            small = cv2.resize(image, (w, h), interpolation=cv2.INTER_LINEAR)
            bright = cv2.subtract(small, np.full_like(small, 150))
            added += cv2.GaussianBlur(bright, (0, 0), 2.5).astype(np.float32) * (1.5 * r.glare)
        # keep is stored in 8 bits as keep * 200 (gain up to 1.27), so multiply scales by 1/200
        keep_u8 = np.clip(keep * 200, 0, 255).astype(np.uint8)
        keep_full = cv2.resize(cv2.merge([keep_u8, keep_u8, keep_u8]), size)
        added_full = cv2.resize(np.clip(added, 0, 255).astype(np.uint8), size)
        return cast(Image, cv2.add(cv2.multiply(image, keep_full, scale=1 / 200), added_full))


def _periodic_noise(
    rng: np.random.Generator, shape: tuple[int, int], feature_px: float
) -> NDArray[np.float32]:
    """Smooth noise in [0, 1] that wraps around, tiled 2 x 2 so any window can be sliced."""
    h, w = shape[0] * 2, shape[1] * 2
    white = rng.standard_normal((h, w))
    fy, fx = np.fft.fftfreq(h)[:, None], np.fft.fftfreq(w)[None, :]
    lowpass = np.exp(-((fx**2 + fy**2) * (2 * np.pi * feature_px) ** 2) / 2)
    field = np.real(np.fft.ifft2(np.fft.fft2(white) * lowpass))
    field = (field - field.min()) / (np.ptp(field) or 1.0)
    return np.tile(field, (2, 2)).astype(np.float32)


def _smoke_weight(
    shape: tuple[int, int], full: tuple[int, int], hot_spots_px: Sequence[tuple[float, float]]
) -> NDArray[np.float32]:
    """Where smoke gathers in the image: some everywhere, more under the roof and near the hot
    spots (projected furnace doors and press)."""
    h, w = shape
    scale_x, scale_y = w / full[0], h / full[1]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    weight = 0.35 + 0.25 * (1 - ys / h)
    sigma = 0.18 * w
    for u, v in hot_spots_px:
        du, dv = xs - u * scale_x, ys - v * scale_y
        weight += 0.8 * np.exp(-(du**2 + dv**2) / (2 * sigma**2))
    clipped: NDArray[np.float32] = np.clip(weight, 0.0, 1.0).astype(np.float32)
    return clipped
