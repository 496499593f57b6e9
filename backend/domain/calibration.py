"""Camera calibration from a survey: the homography and vertical displacement of equation 2.

The paper (section 3.2.1) localizes a crane seen at pixel p at height z as
``q(z) = H_c (p + z * zhat_c)`` (equation 2): ``H_c`` maps image pixels to the floor (z = 0) in
mm, and ``zhat_c`` (pixels per mm of height) shifts an elevated point's pixel onto the pixel of
the floor point directly below it. Section 4.1 says both were "derived once from floorplan
measurements"; this module derives them from a ``CameraSurvey`` (``backend.domain.survey``):

- ``H_c`` by the normalised direct linear transform (Hartley and Zisserman, Alg. 4.2) on at
  least four floor points, then refined by Levenberg-Marquardt to minimise the reprojection
  error *in the image* (the floor positions are surveyed, the pixels are what is noisy), with
  optional RANSAC for surveys with blunders.
- ``zhat_c`` by least squares over the height points: with ``d_i = p_floor,i - p_elevated,i``
  it minimises ``sum ||d_i - h_i zhat||^2``, i.e. ``zhat = sum h_i d_i / sum h_i^2``, the mean
  of ``d_i / h_i`` weighted by ``h_i^2``. ``p_floor`` is the measured pixel of the floor point
  below, or ``H_c^-1 floor_mm`` when only its floor position is known.
- the full 3x4 projection matrix ``P`` (issue 4's projective model) by normalised DLT plus
  Levenberg-Marquardt from all points as 3-D correspondences (floor points at z = 0, elevated
  points at (x, y, h)), when there are at least six and they are not coplanar.

How good is the paper's constant vector? ``zhat`` is exact only where vertical lines are
parallel in the image and the image scale does not change with depth; neither holds for a
camera tilted down onto a 67 m yard. On the twin's Fig. 5 layout (c1, c2 12 m up at either end
looking along the yard, c3 12 m up on the y = 0 wall looking across; 640x480, 72 deg), with a
noise-free survey, a point at a known height over the work area (1 m grid, outside the
furnaces) seen by one camera is put this far from its true (x, y) (mean / max, mm;
``sim.survey.equation2_error_table``, printed by ``tests/unit/test_calibration.py`` with -s)::

    camera   eq. 2: z=1000     z=3000        z=5000      P, 0.7 px survey: z=1000..5000
    c1       1147 / 3509     3281 /  9440   5319 / 14248   27..33 / 114..132
    c2       1346 / 4502     3742 / 11861   5894 / 17611   43..53 / 153..219
    c3        223 /  470      742 /  1606   1559 /  3057   17..35 /  62..90

With P (solving for (x, y) at the known z) the same points are exact to 0.1 mm from a
noise-free survey and within the figures on the right from a 0.7 px one. Eq. 2's error grows
about linearly with z: it ignores that the image shift per mm of height is several times
larger near the camera than 60 m away, so the longitudinal cameras suffer most.

Everything here is pure: arrays in, arrays out. ``CalibrationError`` locates each problem at a
field path of the survey (``cameras.c1.floor_points``) so the command line can name its line.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.domain.survey import CameraSurvey

Array = NDArray[np.float64]

MIN_FLOOR_POINTS = 4
MIN_PROJECTION_POINTS = 6
_COLLINEAR_RATIO = 1e-3
"""Second over first singular value of the centred, normalised points below which they lie on
one line (for a 67 m yard: within about 3 cm of it)."""
_COPLANAR_RATIO = 1e-3
_RANK_RATIO = 1e-9
"""Second-smallest over largest singular value of the DLT system below which its null space
has more than one dimension (e.g. three of four points on one line)."""


class CalibrationError(ValueError):
    """A survey that cannot calibrate a camera, located at a field path of the survey."""

    def __init__(self, loc: tuple[int | str, ...], problem: str) -> None:
        super().__init__(f"{'.'.join(str(part) for part in loc)}: {problem}")
        self.loc = loc
        self.problem = problem


class DegenerateError(ValueError):
    """Points in a configuration that does not determine the transform."""


@dataclass(frozen=True)
class PointResidual:
    name: str
    image_px: float
    """Distance in the image between where the point was seen and where the model puts it."""
    floor_mm: float
    """Distance on the floor between the surveyed position and the model's."""


@dataclass(frozen=True)
class CalibrationReport:
    """How well the estimated calibration fits its own survey."""

    floor_point_count: int
    height_point_count: int
    floor_residuals: tuple[PointResidual, ...]
    """Per floor point: floor_mm through H^-1 versus the seen pixel; the seen pixel through H
    versus floor_mm."""
    outliers: tuple[str, ...]
    """Floor points RANSAC left out of the fit (empty without RANSAC)."""
    displacement_rms_px: float
    """RMS of ``||d_i - h_i zhat||`` over the height points."""
    equation2_residuals: tuple[PointResidual, ...]
    """Per height point: eq. 2 at its height, ``H (p + h zhat)``, versus the floor point below."""
    projective_residuals: tuple[PointResidual, ...]
    """Per height point, where P was estimated: P solved for (x, y) at its height, versus the
    floor point below (``image_px`` is P's reprojection error of the elevated point)."""
    projection_point_count: int
    projection_rms_px: float | None
    projection_max_px: float | None
    projection_note: str
    """Why P was or was not estimated."""

    @property
    def reprojection_rms_px(self) -> float:
        return _rms([r.image_px for r in self.floor_residuals if r.name not in self.outliers])

    @property
    def reprojection_max_px(self) -> float:
        return max(r.image_px for r in self.floor_residuals if r.name not in self.outliers)

    @property
    def floor_rms_mm(self) -> float:
        return _rms([r.floor_mm for r in self.floor_residuals if r.name not in self.outliers])

    @property
    def floor_max_mm(self) -> float:
        return max(r.floor_mm for r in self.floor_residuals if r.name not in self.outliers)

    @property
    def worst_floor_point(self) -> PointResidual:
        return max(self.floor_residuals, key=lambda r: r.image_px)

    @property
    def equation2_rms_mm(self) -> float:
        return _rms([r.floor_mm for r in self.equation2_residuals])

    @property
    def equation2_max_mm(self) -> float:
        return max(r.floor_mm for r in self.equation2_residuals)

    @property
    def projective_rms_mm(self) -> float | None:
        if not self.projective_residuals:
            return None
        return _rms([r.floor_mm for r in self.projective_residuals])


@dataclass(frozen=True)
class CameraCalibration:
    """One camera's calibration: what the site file's ``Camera`` holds."""

    camera_id: str
    homography: Array
    """H_c, 3x3: image (u, v, 1) to floor (x, y, 1) mm at z = 0, normalised so H[2, 2] = 1."""
    vertical_displacement: Array
    """zhat_c, (2,): pixels per mm of height, from an elevated point towards the floor."""
    projection: Array | None
    """P, 3x4: floor (x, y, z, 1) mm to pixels, scaled so its third row gives depth in mm."""
    report: CalibrationReport = field(repr=False)


def calibrate_camera(
    camera_id: str,
    survey: CameraSurvey,
    *,
    ransac_threshold_px: float | None = None,
    seed: int = 0,
) -> CameraCalibration:
    """Estimate H_c, zhat_c and (where the points allow) P for one surveyed camera.

    ``ransac_threshold_px``: if given, fit H to the largest set of floor points that agree
    within this many pixels and report the rest as outliers (``seed`` draws the samples).
    Raises ``CalibrationError`` located at ``cameras.<id>.<field>`` of the survey.
    """
    loc: tuple[int | str, ...] = ("cameras", camera_id)
    floor = survey.floor_points
    if len(floor) < MIN_FLOOR_POINTS:
        raise CalibrationError(
            (*loc, "floor_points"),
            f"{len(floor)} floor point{'s' if len(floor) != 1 else ''}; "
            f"a homography needs at least {MIN_FLOOR_POINTS}, not all on one line",
        )
    if not survey.height_points:
        raise CalibrationError(
            (*loc, "height_points"),
            "no height points; the vertical displacement vector needs at least one point of "
            "known height above a known floor point",
        )
    seen_px = np.array([p.image_px for p in floor], dtype=float)
    floor_mm = np.array([p.floor_mm for p in floor], dtype=float)
    for points, what in ((floor_mm, "floor_mm"), (seen_px, "image_px")):
        if _flatness(points) < _COLLINEAR_RATIO:
            raise CalibrationError(
                (*loc, "floor_points"),
                f"the floor points' {what} lie on one line; a homography needs points that "
                "span the floor (at least four, no three of four on one line)",
            )
    inliers = np.ones(len(floor), dtype=bool)
    try:
        if ransac_threshold_px is not None:
            inliers = _ransac_inliers(floor_mm, seen_px, ransac_threshold_px, seed)
        floor_to_image = fit_projective_map(floor_mm[inliers], seen_px[inliers])
    except DegenerateError as exc:
        raise CalibrationError((*loc, "floor_points"), str(exc)) from exc
    homography = normalise_homography(np.linalg.inv(floor_to_image))
    floor_residuals = tuple(
        PointResidual(
            point.name,
            float(np.linalg.norm(image - seen)),
            float(np.linalg.norm(on_floor - xy)),
        )
        for point, image, seen, on_floor, xy in zip(
            floor,
            apply_homography(floor_to_image, floor_mm),
            seen_px,
            apply_homography(homography, seen_px),
            floor_mm,
            strict=True,
        )
    )

    heights = np.array([p.height_mm for p in survey.height_points], dtype=float)
    elevated_px = np.array([p.image_px for p in survey.height_points], dtype=float)
    below_px = np.array(
        [
            p.floor_image_px
            if p.floor_image_px is not None
            else apply_homography(floor_to_image, np.array([p.floor_mm], dtype=float))[0]
            for p in survey.height_points
        ],
        dtype=float,
    )
    below_mm = np.array(
        [
            p.floor_mm
            if p.floor_mm is not None
            else apply_homography(homography, np.array([p.floor_image_px], dtype=float))[0]
            for p in survey.height_points
        ],
        dtype=float,
    )
    zhat = estimate_vertical_displacement(elevated_px, below_px, heights)
    displacement_residual = below_px - elevated_px - heights[:, None] * zhat
    equation2 = floor_at_height(homography, zhat, elevated_px, heights)
    equation2_residuals = tuple(
        PointResidual(point.name, float(np.linalg.norm(res_px)), float(np.linalg.norm(q - xy)))
        for point, res_px, q, xy in zip(
            survey.height_points, displacement_residual, equation2, below_mm, strict=True
        )
    )

    world = np.vstack(
        [
            np.column_stack([floor_mm[inliers], np.zeros(int(inliers.sum()))]),
            np.column_stack([below_mm, heights]),
        ]
    )
    image = np.vstack([seen_px[inliers], elevated_px])
    projection, projection_note = _projection_or_reason(world, image)
    projection_errors = (
        None
        if projection is None
        else np.linalg.norm(project_points(projection, world) - image, axis=1)
    )
    projective_residuals: tuple[PointResidual, ...] = ()
    if projection is not None:
        projective_residuals = tuple(
            PointResidual(
                point.name, float(np.linalg.norm(pixel - seen)), float(np.linalg.norm(xy - truth))
            )
            for point, pixel, seen, xy, truth in zip(
                survey.height_points,
                project_points(projection, np.column_stack([below_mm, heights])),
                elevated_px,
                floor_from_projection(projection, elevated_px, heights),
                below_mm,
                strict=True,
            )
        )
    report = CalibrationReport(
        floor_point_count=len(floor),
        height_point_count=len(survey.height_points),
        floor_residuals=floor_residuals,
        outliers=tuple(p.name for p, keep in zip(floor, inliers, strict=True) if not keep),
        displacement_rms_px=_rms(np.linalg.norm(displacement_residual, axis=1)),
        equation2_residuals=equation2_residuals,
        projective_residuals=projective_residuals,
        projection_point_count=len(world),
        projection_rms_px=None if projection_errors is None else _rms(projection_errors),
        projection_max_px=None if projection_errors is None else float(projection_errors.max()),
        projection_note=projection_note,
    )
    return CameraCalibration(camera_id, homography, zhat, projection, report)


def estimate_vertical_displacement(
    elevated_px: ArrayLike,
    floor_px: ArrayLike,
    heights_mm: ArrayLike,
    weights: ArrayLike | None = None,
) -> Array:
    """zhat (2,), pixels per mm: the least-squares ``d_i ~ h_i zhat``, ``d_i = floor - elevated``.

    ``elevated_px``, ``floor_px``: (N, 2); ``heights_mm``: (N,), none zero; ``weights``: (N,)
    optional per-point weights (e.g. inverse variance of the pixels). Equal weights give
    ``sum h_i d_i / sum h_i^2``.
    """
    elevated = np.asarray(elevated_px, dtype=float).reshape(-1, 2)
    below = np.asarray(floor_px, dtype=float).reshape(-1, 2)
    heights = np.asarray(heights_mm, dtype=float).reshape(-1)
    w = np.ones_like(heights) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if not (len(elevated) == len(below) == len(heights) == len(w)) or len(heights) == 0:
        raise ValueError("need the same number (at least one) of elevated, floor points, heights")
    denominator = float(np.sum(w * heights**2))
    if denominator <= 0:
        raise ValueError("heights must not all be zero")
    result: Array = np.sum((w * heights)[:, None] * (below - elevated), axis=0) / denominator
    return result


def floor_at_height(
    homography: ArrayLike, zhat: ArrayLike, pixels: ArrayLike, heights_mm: ArrayLike
) -> Array:
    """Equation 2: ``q(z) = H (p + z zhat)`` for (N, 2) pixels at (N,) heights -> (N, 2) mm."""
    p = np.asarray(pixels, dtype=float).reshape(-1, 2)
    z = np.broadcast_to(np.asarray(heights_mm, dtype=float), (len(p),))
    return apply_homography(homography, p + z[:, None] * np.asarray(zhat, dtype=float))


def floor_from_projection(projection: ArrayLike, pixels: ArrayLike, heights_mm: ArrayLike) -> Array:
    """The projective model's answer to eq. 2: (x, y) of the point at height z seen at p.

    With P known, the pixel of (x, y, z) is ``P [x, y, z, 1]``; for a known z that is a
    homography of (x, y), inverted exactly. (N, 2) pixels, (N,) heights -> (N, 2) mm.
    """
    matrix = np.asarray(projection, dtype=float)
    p = np.asarray(pixels, dtype=float).reshape(-1, 2)
    z = np.broadcast_to(np.asarray(heights_mm, dtype=float), (len(p),))
    out = np.empty_like(p)
    for i, (pixel, height) in enumerate(zip(p, z, strict=True)):
        plane = np.column_stack([matrix[:, 0], matrix[:, 1], matrix[:, 2] * height + matrix[:, 3]])
        out[i] = apply_homography(np.linalg.inv(plane), pixel[None, :])[0]
    return out


def apply_homography(matrix: ArrayLike, points: ArrayLike) -> Array:
    """(N, 2) points through a 3x3 projective map -> (N, 2)."""
    return _apply(np.asarray(matrix, dtype=float), np.asarray(points, dtype=float).reshape(-1, 2))


def project_points(projection: ArrayLike, points_mm: ArrayLike) -> Array:
    """(N, 3) floorplan points through a 3x4 projection matrix -> (N, 2) pixels."""
    return _apply(
        np.asarray(projection, dtype=float), np.asarray(points_mm, dtype=float).reshape(-1, 3)
    )


def normalise_homography(matrix: ArrayLike) -> Array:
    """Scale a homography so H[2, 2] = 1 (or, where that is ~0, to unit norm, H[2, 2] >= 0)."""
    h = np.asarray(matrix, dtype=float)
    if abs(h[2, 2]) > 1e-12 * np.linalg.norm(h):
        return np.asarray(h / h[2, 2], dtype=float)
    h = h / np.linalg.norm(h)
    return np.asarray(h if h[2, 2] >= 0 else -h, dtype=float)


def normalise_projection(projection: ArrayLike, points_mm: ArrayLike) -> Array:
    """Scale P so ``||P[2, :3]|| = 1`` and the surveyed points lie in front (depth > 0)."""
    p = np.asarray(projection, dtype=float)
    p = p / np.linalg.norm(p[2, :3])
    world = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    depth = p[2, :3] @ world.T + p[2, 3]
    return np.asarray(p if np.median(depth) > 0 else -p, dtype=float)


def fit_projective_map(source: ArrayLike, image_px: ArrayLike, iterations: int = 50) -> Array:
    """The projective map from n-D points to pixels minimising the image error, least squares.

    ``source``: (N, n) points (n = 2 for a floor homography, 3 for a camera's P); ``image_px``:
    (N, 2). Normalised DLT, then Levenberg-Marquardt on the pixel residuals. Returns the
    3 x (n + 1) matrix. Raises ``DegenerateError`` when the points do not determine it.
    """
    src = np.asarray(source, dtype=float)
    dst = np.asarray(image_px, dtype=float)
    dims = src.shape[1]
    src_t = _similarity(src)
    dst_t = _similarity(dst)
    src_n = _apply(src_t, src, keep_homogeneous=True)
    dst_n = _apply(dst_t, dst)
    initial = _dlt(src_n, dst_n)
    refined = _levenberg_marquardt(initial, src_n, dst_n, iterations)
    matrix: Array = np.linalg.inv(dst_t) @ refined @ src_t
    if dims == 2:
        return normalise_homography(matrix)
    return matrix


def _dlt(src_h: Array, dst: Array) -> Array:
    """Direct linear transform on normalised points: src_h (N, n+1) homogeneous, dst (N, 2)."""
    count, width = src_h.shape
    unknowns = 3 * width
    if 2 * count < unknowns - 1:
        raise DegenerateError(
            f"{count} points give {2 * count} equations; the map has {unknowns - 1} unknowns"
        )
    rows = np.zeros((2 * count, unknowns))
    rows[0::2, 0:width] = src_h
    rows[0::2, 2 * width :] = -dst[:, :1] * src_h
    rows[1::2, width : 2 * width] = src_h
    rows[1::2, 2 * width :] = -dst[:, 1:] * src_h
    _, singular, vt = np.linalg.svd(rows)
    if len(singular) < unknowns:
        singular = np.concatenate([singular, np.zeros(unknowns - len(singular))])
    if singular[-2] < _RANK_RATIO * singular[0]:
        raise DegenerateError(
            "the points do not determine the transform (three of four on one line, or "
            "fewer independent points than needed)"
        )
    return np.asarray(vt[-1].reshape(3, width), dtype=float)


def _levenberg_marquardt(matrix: Array, src_h: Array, dst: Array, iterations: int) -> Array:
    """Minimise sum ||proj(M, src) - dst||^2 over M (3 x k), M kept at unit norm (its gauge)."""
    m = matrix.ravel() / np.linalg.norm(matrix)
    residual = _residuals(m, src_h, dst)
    cost = float(residual @ residual)
    damping = 1e-3
    converged = False
    for _ in range(iterations):
        jacobian = _jacobian(m, src_h)
        normal = jacobian.T @ jacobian
        gradient = jacobian.T @ residual
        # The scale of M is free: step only orthogonally to M (plus damping).
        gauge = np.outer(m, m) * max(float(np.trace(normal)), 1.0)
        improved = False
        while damping < 1e12:
            lhs = normal + damping * np.diag(np.diag(normal) + 1e-12) + gauge
            step = np.linalg.solve(lhs, -gradient)
            candidate = m + step
            candidate /= np.linalg.norm(candidate)
            trial = _residuals(candidate, src_h, dst)
            trial_cost = float(trial @ trial)
            if np.isfinite(trial_cost) and trial_cost <= cost:
                converged = (
                    cost - trial_cost <= 1e-15 * max(cost, 1e-30)
                    or float(np.linalg.norm(step)) < 1e-14
                )
                m, residual, cost = candidate, trial, trial_cost
                damping = max(damping / 10, 1e-12)
                improved = True
                break
            damping *= 10
        if not improved or converged:
            break
    return m.reshape(matrix.shape)


def _residuals(m: Array, src_h: Array, dst: Array) -> Array:
    matrix = m.reshape(3, src_h.shape[1])
    projected = src_h @ matrix.T
    return np.asarray((projected[:, :2] / projected[:, 2:] - dst).ravel(), dtype=float)


def _jacobian(m: Array, src_h: Array) -> Array:
    width = src_h.shape[1]
    matrix = m.reshape(3, width)
    projected = src_h @ matrix.T
    w = projected[:, 2:]
    u = projected[:, :1] / w
    v = projected[:, 1:2] / w
    jacobian = np.zeros((2 * len(src_h), 3 * width))
    jacobian[0::2, 0:width] = src_h / w
    jacobian[0::2, 2 * width :] = -u * src_h / w
    jacobian[1::2, width : 2 * width] = src_h / w
    jacobian[1::2, 2 * width :] = -v * src_h / w
    return jacobian


def _ransac_inliers(floor_mm: Array, seen_px: Array, threshold_px: float, seed: int) -> Array:
    """The largest set of floor points that one homography fits within ``threshold_px``."""
    rng = np.random.default_rng(seed)
    count = len(floor_mm)
    best = np.zeros(count, dtype=bool)
    src_t = _similarity(floor_mm)
    dst_t = _similarity(seen_px)
    src_n = _apply(src_t, floor_mm, keep_homogeneous=True)
    dst_n = _apply(dst_t, seen_px)
    for _ in range(500):
        sample = rng.choice(count, size=MIN_FLOOR_POINTS, replace=False)
        try:
            candidate = np.linalg.inv(dst_t) @ _dlt(src_n[sample], dst_n[sample]) @ src_t
        except DegenerateError:
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            errors = np.linalg.norm(apply_homography(candidate, floor_mm) - seen_px, axis=1)
        inliers = errors < threshold_px
        if inliers.sum() > best.sum():
            best = inliers
    if best.sum() < MIN_FLOOR_POINTS:
        raise DegenerateError(
            f"no homography fits four or more floor points within {threshold_px:g} px"
        )
    return best


def _projection_or_reason(world: Array, image: Array) -> tuple[Array | None, str]:
    if len(world) < MIN_PROJECTION_POINTS:
        return None, (
            f"not estimated: {len(world)} points, the projective model needs "
            f"{MIN_PROJECTION_POINTS} or more"
        )
    if _flatness(world) < _COPLANAR_RATIO:
        return None, "not estimated: all points lie in one plane (add points of known height)"
    try:
        projection = fit_projective_map(world, image)
    except DegenerateError as exc:
        return None, f"not estimated: {exc}"
    return normalise_projection(projection, world), f"estimated from {len(world)} points"


def _flatness(points: Array) -> float:
    """Smallest over largest singular value of the centred points: 0 when they span less."""
    centred = points - points.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    if len(singular) < points.shape[1] or singular[0] == 0:
        return 0.0
    return float(singular[-1] / singular[0])


def _similarity(points: Array) -> Array:
    """Hartley's normalisation: centroid to the origin, mean distance sqrt(n)."""
    dims = points.shape[1]
    centroid = points.mean(axis=0)
    spread = float(np.mean(np.linalg.norm(points - centroid, axis=1)))
    scale = np.sqrt(dims) / spread if spread > 0 else 1.0
    transform = np.eye(dims + 1)
    transform[:dims, :dims] *= scale
    transform[:dims, dims] = -scale * centroid
    return transform


def _apply(matrix: Array, points: Array, *, keep_homogeneous: bool = False) -> Array:
    homogeneous = np.column_stack([points, np.ones(len(points))])
    mapped = homogeneous @ matrix.T
    if keep_homogeneous:
        return np.asarray(mapped / mapped[:, -1:], dtype=float)
    return np.asarray(mapped[:, :-1] / mapped[:, -1:], dtype=float)


def _rms(values: ArrayLike) -> float:
    array = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(array**2))) if array.size else 0.0
