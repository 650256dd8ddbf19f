"""Marker pose from the ceiling camera image: detection, planar fit, latency.

The estimate: ``cv2.aruco.ArucoDetector`` finds the marker (sub-pixel corner
refinement, ``CORNER_REFINE_SUBPIX``); straight-line fits to the marker's four
outer edges then place the corners about 5x more accurately
(:func:`refine_corners_with_edges`: 0.08 px RMS instead of 0.44 px on the
default camera); the four corners are back-projected through the camera
model onto the known marker plane (z = marker height above the floor), and a
2D rigid transform (Kabsch in the plane) maps the marker's corners in the body
frame onto them. For a camera that looks straight down this is far more
accurate than an unconstrained PnP, which has to find the (ambiguous) tilt from
the same four points; :func:`ippe_pose_from_corners` (``SOLVEPNP_IPPE_SQUARE``)
is kept as a cross-check only.
"""

# No `from __future__ import annotations`: DetectionFaults is loaded from YAML
# (pydrake.common.yaml needs the field types at run time).
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from systems.model.angles import rotation_2d, wrap_angle
from systems.model.validation import check
from vision.imaging import CameraCalibration
from vision.marker import MarkerConfig, aruco_dictionary, marker_image
from vision.scene import CameraConfig, backproject_rays, marker_plane_height_m

# --------------------------------------------------------------------------
# Detection and pose estimation (plain functions, usable without Drake).
# --------------------------------------------------------------------------


def make_detector(
    marker_config: MarkerConfig,
    *,
    refine_win_size: int = 5,
    refine_relative_win: float = 0.5,
    refine_max_iterations: int = 50,
    refine_min_accuracy: float = 0.001,
    bit_px_per_cell: int = 8,
    bit_ignored_margin: float = 0.3,
) -> cv2.aruco.ArucoDetector:
    """An ``ArucoDetector`` for the marker's dictionary with sub-pixel corner
    refinement (``CORNER_REFINE_SUBPIX``).

    Reading the bits: each candidate is resampled at ``bit_px_per_cell``
    pixels per cell (OpenCV's default is 4) and only the middle of each cell
    counts (``bit_ignored_margin`` of a cell on each side is ignored; the
    default is 0.13). A blurred cell is darkest (or brightest) in its
    middle: with the 0.28 m marker (5.2 px cells) under a Gaussian blur of
    1.8 px, 20 of 20 frames decode with these values and none with OpenCV's.

    OpenCV sizes ``cornerSubPix``'s half-window as the smaller of
    ``refine_win_size`` and ``refine_relative_win`` times the imaged marker
    cell (module): a window that reaches past the one-cell black border into
    the data bits pulls the corner off by pixels (measured: a 7 x 7 window on
    4.4 px cells gave 1.2 px RMS corner error, a 5 x 5 one 0.4 px). The
    default camera images a cell of the default marker with about 5.2 px,
    giving a half-window of int(0.5 * 5.2) = 2 px (5 x 5). (A relative size
    of 0 forces a 3 x 3 window.)
    """
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = int(refine_win_size)
    params.relativeCornerRefinmentWinSize = float(refine_relative_win)
    params.cornerRefinementMaxIterations = int(refine_max_iterations)
    params.cornerRefinementMinAccuracy = float(refine_min_accuracy)
    params.perspectiveRemovePixelPerCell = int(bit_px_per_cell)
    params.perspectiveRemoveIgnoredMarginPerCell = float(bit_ignored_margin)
    return cv2.aruco.ArucoDetector(
        aruco_dictionary(marker_config.dictionary), params, cv2.aruco.RefineParameters()
    )


def detect_marker(
    detector: cv2.aruco.ArucoDetector, gray: np.ndarray, marker_id: int
) -> np.ndarray | None:
    """Refined corners (4, 2) float64 [px], TL, TR, BR, BL, of marker
    ``marker_id`` in the grey image, or None if it is not found."""
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None:
        return None
    for k, found in enumerate(ids.ravel()):
        if found == marker_id:
            return corners[k].reshape(4, 2).astype(np.float64)
    return None


def _bilinear(gray: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples of a 2D image at float pixel coordinates (in range)."""
    return _bilinear_uv(gray, np.stack([u, v], dtype=np.float64))


def _bilinear_uv(gray: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """:func:`_bilinear` at the points ``uv`` (2, ...), float64: u and v
    stacked, so that each step is one array operation for both."""
    whole = np.floor(uv)
    frac = uv - whole
    rest = 1.0 - frac
    # The four neighbours by flat index (cheaper than 2D fancy indexing); the
    # integer index computed in floating point, exactly.
    width = gray.shape[1]
    flat = gray.ravel()
    right = flat[1:]  # right[k] = flat[k + 1]
    k = (whole[1] * width + whole[0]).astype(np.intp)
    p00, p01 = flat.take(k), right.take(k)
    k += width
    p10, p11 = flat.take(k), right.take(k)
    fu, fv = frac
    gu, gv = rest
    # (p00 gu + p01 fu) gv + (p10 gu + p11 fu) fv, in place.
    p00 *= gu
    p01 *= fu
    p00 += p01
    p00 *= gv
    p10 *= gu
    p11 *= fu
    p10 += p11
    p10 *= fv
    p00 += p10
    return p00


#: Each corner's next one (np.roll by -1 over 4 rows).
_NEXT = np.array([1, 2, 3, 0])
#: A direction (x, y) times this, reversed, is its normal (y, -x).
_FLIP = np.array([1.0, -1.0])


def _row_medians(rows: np.ndarray) -> np.ndarray:
    """np.median(rows, axis=1) of a finite 2D array, as numpy computes it
    (the mean of the two middle order statistics), without its wrappers."""
    n = rows.shape[1]
    half = n // 2
    # A sort of these short rows is cheaper than np.partition's selection
    # (the same order statistics).
    ordered = np.sort(rows, axis=1)
    if n % 2:
        return ordered[:, half]
    return (ordered[:, half - 1] + ordered[:, half]) / 2.0


@lru_cache(maxsize=64)
def _fractions(count: int) -> np.ndarray:
    """np.linspace(0, 1, count), read-only (the profiles along a side)."""
    frac = np.linspace(0.0, 1.0, count)
    frac.flags.writeable = False
    return frac


@lru_cache(maxsize=64)
def _profile_steps(count: int, step: float) -> np.ndarray:
    """step * (np.arange(count) + 0.5), read-only (a profile's samples from
    its start)."""
    steps = step * (np.arange(count) + 0.5)
    steps.flags.writeable = False
    return steps


def refine_corners_with_edges(
    gray: np.ndarray,
    corners: np.ndarray,
    cells: int,
    *,
    iterations: int = 3,
    max_shift_cells: float = 1.0,
    undistort=None,
) -> np.ndarray | None:
    """Corners from straight-line fits to the four outer edges of the marker.

    ``cornerSubPix`` (ArUco's ``CORNER_REFINE_SUBPIX``) locates an L-shaped
    corner only to a few tenths of a pixel, and not without bias. The four
    outer edges of the black square carry far more information: along each
    side (corners excluded) this samples intensity profiles across the edge,
    places the edge in each profile by the area under the normalised step
    (unbiased for any symmetric blur, such as the renderer's texture
    filter), fits a straight line to those points and intersects the lines of
    neighbouring sides. The profiles stay within the black border and the
    white quiet zone (both one cell wide): ``cells`` is the number of cells
    across the black square.

    ``corners`` (4, 2) TL, TR, BR, BL in pixels of ``gray``. Returns the
    refined corners, or None if the marker is too small, too close to the
    image border, or a corner would move more than ``max_shift_cells`` cells.

    ``undistort``: a function from the frame's pixels (N, 2) to ideal
    (pinhole) pixels (the calibrated lens model). The profiles are sampled
    in the frame, where a distorted edge is slightly curved; on the last
    pass the edge points are undistorted before the lines are fitted, so
    the lines are straight, and the corners come back in ideal pixels.

    ``cornerSubPix`` now and then puts one corner 1 to 2.5 px off (about 2 %
    of the frames at some poses, which costs 1.5 to 2 degrees); the line fits
    do not depend on it, so the default guard is one whole cell (5.2 px with
    the default camera and marker).
    """
    corners = np.asarray(corners, dtype=np.float64)
    # The samples' arithmetic is in double precision: convert the image once
    # rather than its samples in every pass.
    gray = np.asarray(gray, dtype=np.float64)
    h, w = gray.shape
    refined = corners.copy()
    ideal_corners = corners
    for iteration in range(iterations):
        a = refined
        sides = refined[_NEXT] - a
        lengths = np.hypot(sides[:, 0], sides[:, 1])
        shortest = lengths.min()
        if shortest < 2.0 * cells:
            return None
        d = sides / lengths[:, None]
        n = d[:, ::-1] * _FLIP  # outward normal (image cw order)
        cell_px = lengths.sum() / 4 / cells
        half = min(max(0.6 * cell_px, 1.0), 4.0)  # profile half-length [px]
        step = 0.25
        offsets = -half + _profile_steps(int(round(2 * half / step)), step)
        margin = half + 1.5
        count = max(4, int(shortest - 2 * margin))
        frac = _fractions(count)
        along = margin + frac[None, :] * (lengths[:, None] - 2 * margin)  # (4, m)
        # Sample points (2, 4, m, k): u and v.
        uv = (
            a.T[:, :, None, None]
            + along[None, :, :, None] * d.T[:, :, None, None]
            + offsets * n.T[:, :, None, None]
        )
        if uv.min() < 0 or uv[0].max() >= w - 1 or uv[1].max() >= h - 1:
            return None
        profiles = _bilinear_uv(gray, uv)
        # The dark and bright ends of the profiles (4 rows each), in one
        # partition.
        k_end = max(1, len(offsets) // 6)
        ends = np.concatenate([profiles[:, :, :k_end], profiles[:, :, -k_end:]])
        levels = _row_medians(ends.reshape(8, -1))
        lo, hi = levels[:4], levels[4:]
        contrast = hi - lo
        if contrast.min() < 20.0:
            return None
        dark = np.subtract(hi[:, None, None], profiles, out=profiles)
        dark /= contrast[:, None, None]
        np.maximum(dark, 0.0, out=dark)
        np.minimum(dark, 1.0, out=dark)
        edge = -half + step * dark.sum(axis=2)  # (4, m) offsets along n
        if undistort is not None and iteration == iterations - 1:
            # Edge points in ideal pixels; fit in the frame of the ideal
            # sides (the same regression, with along and edge re-measured).
            found = (
                a[:, None, :]
                + along[:, :, None] * d[:, None, :]
                + edge[:, :, None] * n[:, None, :]
            )
            # One call for the edge points, the corners and the input ones.
            m = found.shape[1]
            ideal = undistort(np.concatenate([found.reshape(-1, 2), a, corners]))
            found = ideal[: 4 * m].reshape(found.shape)
            a, ideal_corners = ideal[4 * m : 4 * m + 4], ideal[4 * m + 4 :]
            sides = a[_NEXT] - a
            d = sides / np.hypot(sides[:, 0], sides[:, 1])[:, None]
            n = d[:, ::-1] * _FLIP
            rel = found - a[:, None, :]
            along = (rel * d[:, None, :]).sum(axis=2)
            edge = (rel * n[:, None, :]).sum(axis=2)
        # Line s = alpha + beta * along for each side (least squares); the
        # means as numpy's (sum / count).
        along_mean = along.sum(axis=1) / count
        x = along - along_mean[:, None]
        # The sums of x edge, x x and edge per side, in one reduction.
        terms = np.empty((3,) + x.shape)
        np.multiply(x, edge, out=terms[0])
        np.multiply(x, x, out=terms[1])
        terms[2] = edge
        sum_xe, sum_xx, sum_e = terms.sum(axis=2)
        beta = sum_xe / sum_xx
        alpha = sum_e / count - beta * along_mean
        refined = _intersect_sides(a, d, n, alpha, beta)
        if refined is None:
            return None
    corners = ideal_corners
    cell_px = np.hypot(*(corners[_NEXT] - corners).T).sum() / 4 / cells
    if np.hypot(*(refined - corners).T).max() > max_shift_cells * cell_px:
        return None
    return refined


def _intersect_sides(a, d, n, alpha, beta) -> np.ndarray | None:
    """The corners (4, 2) where the fitted lines of neighbouring sides meet
    (corner i: sides i - 1 and i), or None if two are parallel. Side i's
    line: the point a_i + alpha_i n_i (at along = 0), the direction
    d_i + beta_i n_i. In Python floats: for four corners that is cheaper
    than numpy's calls, with the same IEEE operations in the same order."""
    lines = [
        (au + al * nu, av + al * nv, du + be * nu, dv + be * nv)
        for (au, av), (du, dv), (nu, nv), al, be in zip(
            a.tolist(), d.tolist(), n.tolist(), alpha.tolist(), beta.tolist()
        )
    ]
    corners = []
    qu, qv, eu, ev = lines[-1]  # side i - 1
    for pu, pv, du, dv in lines:
        # p_prev + s (d_prev) = p + t d, by Cramer's rule for s.
        minus_du, minus_dv = -du, -dv
        det = eu * minus_dv - ev * minus_du
        if det == 0.0:
            return None
        s = ((pu - qu) * minus_dv - (pv - qv) * minus_du) / det
        corners.append((qu + s * eu, qv + s * ev))
        qu, qv, eu, ev = pu, pv, du, dv
    return np.array(corners)


def fit_rigid_2d(model: np.ndarray, observed: np.ndarray):
    """Least-squares 2D rigid transform: observed ~ R(theta) model + t.

    Returns (theta, t (2,), rms residual). Closed form (Kabsch in the plane):
    theta = atan2(sum m x o, sum m . o) over the centred point sets.
    """
    mc = model.mean(axis=0)
    return _fit_rigid_2d_centred(model, mc, model - mc, observed)


def _fit_rigid_2d_centred(model, mc, m, observed):
    """:func:`fit_rigid_2d` with the model's mean ``mc`` and the centred
    model ``m`` = model - mc given."""
    oc = observed.mean(axis=0)
    o = observed - oc
    theta = math.atan2(
        float(np.sum(m[:, 0] * o[:, 1] - m[:, 1] * o[:, 0])),
        float(np.sum(m[:, 0] * o[:, 0] + m[:, 1] * o[:, 1])),
    )
    R = rotation_2d(theta)
    t = oc - R @ mc
    residual = observed - (model @ R.T + t)
    return theta, t, float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


class PlanarMarkerModel:
    """Back-projection of marker corners onto the marker plane, precomputed
    for one camera (intrinsics K in OpenCV convention, pose X_WC)."""

    def __init__(self, K: np.ndarray, X_WC, plane_z_m: float, corners_body: np.ndarray):
        self.K = np.asarray(K, dtype=float)
        self.R_WC = X_WC.rotation().matrix().copy()
        self.p_WC = X_WC.translation().copy()
        self.plane_z = float(plane_z_m)
        self.corners_body = np.asarray(corners_body, dtype=float)
        self.X_WC = X_WC
        self._body_mean = self.corners_body.mean(axis=0)
        self._body_centred = self.corners_body - self._body_mean

    def backproject(self, corners_px: np.ndarray) -> np.ndarray:
        """World (x, y) of the pixels on the marker plane, (N, 2)."""
        return backproject_rays(corners_px, self.K, self.R_WC, self.p_WC, self.plane_z)

    def project(self, points_xy: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of world points (x, y) on the marker plane."""
        pts = np.column_stack([points_xy, np.full(len(points_xy), self.plane_z)])
        p_C = (pts - self.p_WC) @ self.R_WC
        uvw = p_C @ self.K.T
        return uvw[:, :2] / uvw[:, 2:3]

    def pose(self, corners_px: np.ndarray):
        """Robot pose (x, y, theta) from the refined corners (TL, TR, BR, BL)
        and the rms fit residual on the plane [m]."""
        theta, t, rms = _fit_rigid_2d_centred(
            self.corners_body,
            self._body_mean,
            self._body_centred,
            self.backproject(corners_px),
        )
        return np.array([t[0], t[1], theta]), rms


def planar_pose_from_corners(
    corners_px, K, X_WC, plane_z_m, marker_config: MarkerConfig
):
    """Robot pose (x, y, theta) and the fit rms [m] by the planar fit."""
    return PlanarMarkerModel(K, X_WC, plane_z_m, marker_config.corners_body()).pose(
        np.asarray(corners_px, dtype=float)
    )


def ippe_pose_from_corners(corners_px, K, X_WC, marker_config: MarkerConfig):
    """Cross-check: robot pose (x, y, theta) and the marker's tilt [rad] from
    ``cv2.solvePnP(..., SOLVEPNP_IPPE_SQUARE)`` (no use of the marker height).

    IPPE's marker frame has x along the image's top edge (TL -> TR), y up the
    image, z out of the marker: corners TL (-s, s), TR (s, s), BR (s, -s),
    BL (-s, -s). The body frame has x = the marker's y and y = -(its x).
    Returns (pose (3,), tilt) or (None, None) if solvePnP fails (it returns
    NaN for some exactly fronto-parallel views, e.g. a marker centred under
    the camera).
    """
    s = 0.5 * marker_config.side_m
    object_points = np.array([[-s, s, 0.0], [s, s, 0.0], [s, -s, 0.0], [-s, -s, 0.0]])
    ok, rvec, tvec = cv2.solvePnP(
        object_points,
        np.asarray(corners_px, dtype=np.float64),
        np.asarray(K, dtype=np.float64),
        None,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    if not ok or not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return None, None
    R_CM = cv2.Rodrigues(rvec)[0]
    R_WC = X_WC.rotation().matrix()
    R_WM = R_WC @ R_CM
    p_WM = R_WC @ tvec.ravel() + X_WC.translation()
    R_MB = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    R_WB = R_WM @ R_MB
    theta = math.atan2(R_WB[1, 0], R_WB[0, 0])
    tilt = math.acos(min(1.0, max(-1.0, R_WB[2, 2])))
    return np.array([p_WM[0], p_WM[1], theta]), tilt


# --------------------------------------------------------------------------
# Frame drops and occlusions.
# --------------------------------------------------------------------------


@dataclass
class DetectionFaults:
    """Frame-drop and occlusion model of the camera loop.

    - ``drop_probability``: each frame is lost with this probability, drawn
      from a counter-based generator keyed by (``seed``, frame index), so a
      run is deterministic and independent of cloning or resetting contexts.
    - ``occlusions``: time intervals [t0, t1) [s] in which the marker is not
      visible (no detection).
    A lost or occluded frame is neither rendered nor detected: the estimator
    holds its last pose and reports it invalid.
    """

    drop_probability: float = 0.0
    occlusions: list[list[float]] = field(default_factory=list)
    #: Seed of the frame drops.
    seed: int = 0

    def __post_init__(self):
        self.validate()

    def validate(self) -> "DetectionFaults":
        check(
            "DetectionFaults.drop_probability",
            self.drop_probability,
            "in [0, 1]",
            lambda v: 0.0 <= v <= 1.0,
        )
        intervals = [[float(v) for v in interval] for interval in self.occlusions]
        for interval in intervals:
            if len(interval) != 2 or not (
                np.isfinite(interval[0])
                and np.isfinite(interval[1])
                and interval[0] < interval[1]
            ):
                raise ValueError(
                    "DetectionFaults.occlusions must be (t0, t1) pairs with "
                    f"t0 < t1; got {interval!r}"
                )
        self.occlusions = intervals
        check(
            "DetectionFaults.seed",
            self.seed,
            "an integer >= 0",
            lambda v: isinstance(v, (int, np.integer)) and v >= 0,
        )
        return self

    def frame_lost(self, frame_index: int, t: float) -> bool:
        for t0, t1 in self.occlusions:
            if t0 <= t < t1:
                return True
        if self.drop_probability <= 0.0:
            return False
        if self.drop_probability >= 1.0:
            return True
        u = np.random.default_rng((int(self.seed), int(frame_index))).random()
        return bool(u < self.drop_probability)


def frame_time_summary(frame_times_s: np.ndarray, skip_first: int = 1) -> dict:
    """Median / 95th percentile / max [ms] of the (N, 3) render, detect and
    estimate times per frame of :meth:`MarkerPoseEstimator.frame_times_s`,
    without the first `skip_first` frames (the first sets up VTK)."""
    times = np.asarray(frame_times_s, dtype=float).reshape(-1, 3)[skip_first:] * 1e3
    if len(times) == 0:
        return {"frames": 0}
    total = times.sum(axis=1)
    return {
        "frames": int(len(times)),
        "total_ms_median": float(np.median(total)),
        "total_ms_p95": float(np.percentile(total, 95)),
        "total_ms_max": float(total.max()),
        "render_ms_median": float(np.median(times[:, 0])),
        "detect_ms_median": float(np.median(times[:, 1])),
        "estimate_ms_median": float(np.median(times[:, 2])),
    }


# --------------------------------------------------------------------------
# The LeafSystem.
# --------------------------------------------------------------------------

#: FIFO entry layout: image time, x, y, theta, valid.
_ENTRY = 5
#: Track group (4): roi valid, centre u, v [px] of the last detection, unwrapped
#: heading of the last valid measurement.
#: Counter group: frames, frames with a detection, frames lost (drop or
#: occlusion), detections by tracking (edges from the predicted corners).
_COUNT_FRAMES, _COUNT_DETECTED, _COUNT_LOST, _COUNT_TRACKED = 0, 1, 2, 3
#: Corners group (18): frame index and frame corners (8) of the last
#: detection, then of the one before (frame index -1: none).
_CORNERS_EMPTY = np.concatenate([[-1.0], np.zeros(8), [-1.0], np.zeros(8)])


#: The pose error (position [m], heading [rad]) a consumer of the estimate
#: should assume with the default camera: with the lab imaging the measured
#: error along the shipped scenarios is 0.6-1.5 mm and 0.09-0.15 degree RMS,
#: 1.9 mm and 0.9 degree at worst (mostly the calibration's smooth bias;
#: ideal frames: 0.15 mm and 0.1 degree RMS).
MEASUREMENT_SIGMAS = (0.001, 0.003)


class MarkerPoseEstimator(LeafSystem):
    """Robot pose from the ceiling camera's color image.

    .. pydrake_system::

        name: MarkerPoseEstimator
        input_ports:
        - color_image
        - window (optional)
        output_ports:
        - pose
        - valid
        - timestamp
        - window_request

    - ``color_image`` (abstract ``ImageRgba8U``): the camera's frame, or a
      window of it. It is evaluated (rendered) only in the periodic capture
      event.
    - ``window`` (4): where ``color_image`` lies in the frame (u0, v0, u1,
      v1 [px]); without it the image is the whole frame.
    - ``pose`` (3): x [m], y [m], theta [rad] of the robot body frame in the
      world, from the image taken at ``timestamp``; theta is unwrapped
      (continuous across +-pi, starting from ``initial_pose``'s heading).
    - ``valid`` (1): 1 if the marker was found in that image, else 0 (the pose
      is then held from the last valid image).
    - ``timestamp`` (1): the time [s] the reported image was taken, -inf
      before the first one is released.
    - ``window_request`` (4): the sensor window (u0, v0, u1, v1 [px], end
      exclusive) the next frame needs: the marker's corners predicted from
      the last detections (as for tracking) grown by
      :meth:`window_half_px`, or the whole frame when there is no
      prediction (no detection in the last ``_TRACK_FRAMES`` frames), to
      (re)acquire the marker. For a
      :class:`~vision.roi_camera.WindowRenderCamera`.

    Capture: a periodic discrete update every ``period_s`` (offset 0) renders,
    detects and estimates, and pushes (time, pose, valid) into a FIFO in the
    discrete state. Release: the entry taken ``latency_s`` earlier is copied
    to the outputs at time t_k + latency_s (a second periodic event with that
    offset, or the same event if the latency is a whole number of periods).
    All outputs are state outputs: no direct feedthrough, no algebraic loops.

    Detection: in a region of interest around the last detection (about
    three marker widths), falling back to the whole image if the marker is
    not found there; then the edge-line corner refinement
    (:func:`refine_corners_with_edges`; ArUco's CORNER_REFINE_SUBPIX corners
    alone give about 0.8 mm and 0.8 degree RMS instead of 0.13 mm and 0.09
    degree). A marker whose edges cannot be fitted counts as not found.

    Time per frame (render, detect, estimate) is profiled on the Python object
    (:meth:`timing_summary`); that is diagnostics only, never read back.

    Lens: with a ``calibration`` (:class:`~vision.imaging.CameraCalibration`,
    what the lab's calibration gave: intrinsics, distortion, camera pose)
    the estimator works with it alone; the ArUco detection runs on the
    distorted frame, and the edge points are undistorted with the
    calibrated lens model before the lines are fitted. A fit whose corners
    do not form the marker's square (rms residual above
    ``max_fit_residual_cells`` cells; 0.1 by default, which one corner
    1.2 px off exceeds) counts as not found. Measured on 40 moving poses:
    at most 0.03 cells on ideal frames (the rigid fit leaves the edge fit's
    small size bias), 0.04 with the lab imaging, 0.08 with its blur
    multiplied by 2.5.

    Tracking: when ArUco cannot read the marker (a blurred cell loses its
    contrast long before an edge does), the edges are fitted from the
    corners predicted by the last two detections (constant image velocity,
    at most ``_TRACK_FRAMES`` frames back). Such a fit counts only if the
    corners stay within one cell of the prediction, the square passes the
    fit gate, and the grey levels at its cell centres correlate with the
    marker's own cells (``_CELL_CORRELATION``). It uses nothing but earlier
    frames. :meth:`frame_counts` reports how many detections were tracked.

    Parameters: ``camera_config`` (frame rate, and without ``calibration``
    the intrinsics and pose: the rendering camera's, exactly),
    ``marker_config``, ``marker_height_m`` (the marker plane above the
    floor; default from the scene's body dimensions), ``period_s`` (default
    1 / frame rate), ``latency_s`` (>= 0), ``faults`` (frame drops and
    occlusions), ``initial_pose`` (held until the first detection; seeds the
    heading unwrapping), ``calibration``, ``max_fit_residual_cells``.
    """

    #: Frames after the last detection in which the marker is tracked.
    _TRACK_FRAMES = 3
    #: Correlation of a tracked square's cell-centre grey levels with the
    #: marker's cells below which it is not the marker. Measured on 30
    #: moving poses: the marker gives at least 0.98 with twice the lab blur,
    #: 0.90 with three times, 0.82 with 3.5 times; the marker turned by 90
    #: or 180 degrees at most 0.22, a plain dark square about 0.
    _CELL_CORRELATION = 0.6

    def __init__(
        self,
        camera_config: CameraConfig | None = None,
        marker_config: MarkerConfig | None = None,
        marker_height_m: float | None = None,
        *,
        period_s: float | None = None,
        latency_s: float = 0.0,
        faults: DetectionFaults | None = None,
        initial_pose=(0.0, 0.0, 0.0),
        calibration: CameraCalibration | None = None,
        max_fit_residual_cells: float = 0.1,
    ):
        super().__init__()
        self.camera_config = camera_config or CameraConfig()
        self.calibration = calibration or CameraCalibration.exact(self.camera_config)
        check(
            "MarkerPoseEstimator.max_fit_residual_cells",
            max_fit_residual_cells,
            "in (0, 1] cells",
            lambda v: 0.0 < v <= 1.0,
        )
        self.marker_config = marker_config or MarkerConfig()
        self.faults = faults or DetectionFaults()
        if marker_height_m is None:
            marker_height_m = marker_plane_height_m(self.marker_config)
        period = self.camera_config.period_s if period_s is None else period_s
        if not (np.isfinite(period) and period > 0.0):
            raise ValueError(
                f"MarkerPoseEstimator.period_s must be > 0 s; got {period_s!r}"
            )
        if not (np.isfinite(latency_s) and 0.0 <= latency_s <= 10.0):
            raise ValueError(
                f"MarkerPoseEstimator.latency_s must be in [0, 10] s; got {latency_s!r}"
            )
        if not (
            np.isfinite(marker_height_m)
            and 0.0 <= marker_height_m < self.camera_config.height_m - 0.1
        ):
            raise ValueError(
                "MarkerPoseEstimator.marker_height_m must be in [0, camera "
                f"height - 0.1 m); got {marker_height_m!r}"
            )
        initial_pose = np.asarray(initial_pose, dtype=float)
        if initial_pose.shape != (3,) or not np.all(np.isfinite(initial_pose)):
            raise ValueError(
                f"MarkerPoseEstimator.initial_pose must be 3 finite values; "
                f"got {initial_pose!r}"
            )
        self.period_s = float(period)
        self.latency_s = float(latency_s)
        self.marker_height_m = float(marker_height_m)
        self._detector = make_detector(self.marker_config)
        self._marker_id = int(self.marker_config.marker_id)
        self.model = PlanarMarkerModel(
            self.calibration.K,
            self.calibration.X_WC,
            marker_height_m,
            self.marker_config.corners_body(),
        )
        self._undistort = (
            self.calibration.undistort if self.calibration.distorted else None
        )
        self._max_fit_rms_m = max_fit_residual_cells * self.marker_config.cell_m
        K = self.model.K
        distance = self.camera_config.height_m - marker_height_m
        marker_px = self.marker_config.total_side_m * K[0, 0] / distance
        self._roi_half = int(math.ceil(1.5 * marker_px)) + 8
        # The window around the predicted corners (black square): its quiet
        # zone (one cell, marker_px / cells_total), the motion the prediction
        # misses in one frame (with a single detection, no velocity: 1.2 m/s
        # over 1/30 s is 40 mm, 4.4 px; 1.5 rad/s turn a corner 0.05 rad,
        # 1.5 px), and ArUco's margin (contours within 3 px of the border
        # are rejected): 10 px.
        cell_px = marker_px / (
            self.marker_config.cells + 2 * self.marker_config.quiet_zone_cells
        )
        self._window_margin = int(math.ceil(cell_px)) + 10

        # Latency in whole periods plus a remainder; FIFO capacity.
        steps = math.floor(self.latency_s / self.period_s + 1e-9)
        remainder = self.latency_s - steps * self.period_s
        self._separate_release = remainder > 1e-9 * self.period_s
        self._fifo_capacity = steps + 2
        self._time_tol = 1e-6 * self.period_s

        self._image_port = self.DeclareAbstractInputPort(
            "color_image", AbstractValue.Make(ImageRgba8U())
        )
        self._window_port = self.DeclareVectorInputPort("window", 4)
        self._full_window = np.array(
            [0.0, 0.0, self.camera_config.width, self.camera_config.height]
        )
        self._pose_index = self.DeclareDiscreteState(initial_pose)
        self._valid_index = self.DeclareDiscreteState(1)
        self._timestamp_index = self.DeclareDiscreteState(BasicVector([-np.inf]))
        fifo = np.zeros((self._fifo_capacity, _ENTRY))
        fifo[:, 0] = -np.inf
        self._fifo_index = self.DeclareDiscreteState(fifo.ravel())
        self._track_index = self.DeclareDiscreteState(
            np.array([0.0, 0.0, 0.0, initial_pose[2]])
        )
        self._count_index = self.DeclareDiscreteState(4)
        self._corners_index = self.DeclareDiscreteState(_CORNERS_EMPTY)
        self._request_index = self.DeclareDiscreteState(self._full_window)
        # The marker's cells, for checking a tracked marker: centres in
        # marker-square coordinates (cell units, x right, y down, as in
        # its image) and +-1 for white / black.
        n = self.marker_config.cells
        image = marker_image(self.marker_config)
        q = self.marker_config.quiet_zone_cells * self.marker_config.cell_px
        c = self.marker_config.cell_px
        rows, cols = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        self._cell_centres = np.column_stack(
            [cols.ravel() + 0.5, rows.ravel() + 0.5]
        ).astype(np.float32)[None]
        self._cell_bits = np.where(
            image[q + rows.ravel() * c + c // 2, q + cols.ravel() * c + c // 2] > 127,
            1.0,
            -1.0,
        )
        self.DeclareStateOutputPort("pose", self._pose_index)
        self.DeclareStateOutputPort("valid", self._valid_index)
        self.DeclareStateOutputPort("timestamp", self._timestamp_index)
        self.DeclareStateOutputPort("window_request", self._request_index)

        if self._separate_release:
            self.DeclarePeriodicDiscreteUpdateEvent(
                self.period_s, 0.0, self._on_capture
            )
            self.DeclarePeriodicDiscreteUpdateEvent(
                self.period_s, remainder, self._on_release
            )
        else:
            self.DeclarePeriodicDiscreteUpdateEvent(
                self.period_s, 0.0, self._on_capture_and_release
            )
        self.reset_timing()

    # -- ports and state access --------------------------------------------

    def get_color_image_input_port(self):
        return self._image_port

    def get_pose_output_port(self):
        return self.GetOutputPort("pose")

    def get_valid_output_port(self):
        return self.GetOutputPort("valid")

    def get_timestamp_output_port(self):
        return self.GetOutputPort("timestamp")

    def window_half_px(self) -> int:
        """Margin [px] of the requested window around the predicted corners."""
        return self._window_margin

    def _window_request(self, corners_state, frame: int) -> np.ndarray:
        """The sensor window for ``frame`` (see ``window_request``)."""
        predicted = self._predict(corners_state, frame)
        if predicted is None:
            return self._full_window
        m = self._window_margin
        lo = np.floor(predicted.min(axis=0)) - m
        hi = np.ceil(predicted.max(axis=0)) + m + 1
        w, h = self._full_window[2], self._full_window[3]
        if hi[0] <= 0 or hi[1] <= 0 or lo[0] >= w or lo[1] >= h:
            return self._full_window
        return np.array(
            [max(0.0, lo[0]), max(0.0, lo[1]), min(w, hi[0]), min(h, hi[1])]
        )

    def frame_counts(self, context) -> dict:
        """Frames captured, with the marker detected (``tracked``: of those,
        found by tracking), and lost (dropped or occluded), read from the
        estimator's context."""
        counts = context.get_discrete_state(self._count_index).get_value()
        frames = int(counts[_COUNT_FRAMES])
        return {
            "frames": frames,
            "detected": int(counts[_COUNT_DETECTED]),
            "lost": int(counts[_COUNT_LOST]),
            "tracked": int(counts[_COUNT_TRACKED]),
            "detection_rate": counts[_COUNT_DETECTED] / frames
            if frames
            else float("nan"),
        }

    # -- profiling -----------------------------------------------------------

    def reset_timing(self):
        self._times = np.zeros((256, 3))
        self._n_times = 0

    def frame_times_s(self) -> np.ndarray:
        """(N, 3) seconds per processed frame: render, detect, estimate."""
        return self._times[: self._n_times].copy()

    def timing_summary(self, skip_first: int = 1) -> dict:
        """Median / 95th percentile / max of the time per processed frame [ms]
        (the first frame, which sets up the VTK pipeline, is skipped)."""
        return frame_time_summary(self.frame_times_s(), skip_first)

    def _record_time(self, render, detect, estimate):
        if self._n_times == len(self._times):
            self._times = np.concatenate([self._times, np.zeros_like(self._times)])
        self._times[self._n_times] = (render, detect, estimate)
        self._n_times += 1

    # -- the measurement -----------------------------------------------------

    def measure(self, rgba: np.ndarray, track=None, predicted=None, origin=(0, 0)):
        """Detect and estimate on one RGBA image (H, W, 4), whose top-left
        pixel is pixel ``origin`` (u, v) of the frame (a window; corners and
        pose are in the whole frame's pixels and calibration).

        ``track`` (roi valid, u, v) seeds the region of interest;
        ``predicted`` (4, 2) frame corners (TL, TR, BR, BL) from the last
        detections let the edges be fitted when ArUco cannot read the bits
        (:meth:`_track`). Returns (pose (3,) or None, centre (u, v) or None,
        detect seconds, estimate seconds). The heading is in (-pi, pi].
        """
        pose, centre, _, _, detect, estimate = self._measure(
            rgba, track, predicted, origin
        )
        return pose, centre, detect, estimate

    def _measure(self, rgba, track, predicted, origin=(0, 0)):
        """:meth:`measure`, plus the marker's frame corners (4, 2) and
        whether it was tracked (edges from ``predicted``) rather than read."""
        t0 = time.perf_counter()
        corners = None
        h, w = rgba.shape[:2]
        ou, ov = int(origin[0]), int(origin[1])
        if track is not None and track[0] > 0.5:
            # The region of interest, in pixels of the image.
            u0 = max(0, int(track[1]) - ou - self._roi_half)
            v0 = max(0, int(track[2]) - ov - self._roi_half)
            u1 = min(w, int(track[1]) - ou + self._roi_half + 1)
            v1 = min(h, int(track[2]) - ov + self._roi_half + 1)
            if u1 - u0 > 16 and v1 - v0 > 16 and (u1 - u0, v1 - v0) != (w, h):
                gray = cv2.cvtColor(rgba[v0:v1, u0:u1], cv2.COLOR_RGBA2GRAY)
                corners = detect_marker(self._detector, gray, self._marker_id)
                offset = (u0 + ou, v0 + ov)
        if corners is None:
            gray = cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY)
            corners = detect_marker(self._detector, gray, self._marker_id)
            offset = (ou, ov)
        refined = None
        if corners is not None:
            # A marker whose edges cannot be fitted counts as not detected:
            # ArUco's own corners are worth about 0.7 degree (median), 2 at
            # worst, and a consumer copes better with a missing frame than
            # with an outlier.
            offset = np.asarray(offset, dtype=float)
            refined = refine_corners_with_edges(
                gray,
                corners,
                self.marker_config.cells,
                undistort=self._undistort_in(offset),
            )
        tracked = False
        if refined is None and predicted is not None:
            offset = np.asarray(offset, dtype=float)
            refined, gray, offset = self._track(gray, offset, predicted)
            tracked = refined is not None
        t1 = time.perf_counter()
        if refined is None:
            return None, None, None, False, t1 - t0, 0.0
        ideal = refined + offset
        pose, rms = self.model.pose(ideal)
        if not rms <= self._max_fit_rms_m:
            return None, None, None, False, t1 - t0, time.perf_counter() - t1
        frame_corners = self.calibration.distort(ideal) if self._undistort else ideal
        centre = frame_corners.mean(axis=0)  # in the frame, for the ROI
        return pose, centre, frame_corners, tracked, t1 - t0, time.perf_counter() - t1

    def _undistort_in(self, offset):
        """The calibrated undistortion for pixels of a region at ``offset``."""
        if self._undistort is None:
            return None
        return lambda px: self._undistort(px + offset) - offset

    def _track(self, gray, offset, predicted):
        """Edges fitted from corners predicted from the last detections, for
        frames whose bits ArUco cannot read (a blurred cell loses contrast
        long before an edge does). Accepted only if the refined corners stay
        within one cell of the prediction and the marker's own cell pattern
        is there (:meth:`_cells_match`). Returns (refined corners (ideal
        pixels of the region) or None, the region's grey image, its offset).
        """
        predicted = np.asarray(predicted, dtype=float)
        h, w = gray.shape
        lo = np.floor(predicted.min(axis=0) - offset) - 12
        hi = np.ceil(predicted.max(axis=0) - offset) + 13
        if lo.min() < 0 or hi[0] > w or hi[1] > h:
            return None, gray, offset
        u0, v0 = int(lo[0]), int(lo[1])
        region = gray[v0 : int(hi[1]), u0 : int(hi[0])]
        offset = offset + np.array([u0, v0], dtype=float)
        refined = refine_corners_with_edges(
            region,
            predicted - offset,
            self.marker_config.cells,
            undistort=self._undistort_in(offset),
        )
        if refined is None or not self._cells_match(region, refined, offset):
            return None, region, offset
        return refined, region, offset

    def _cells_match(self, region, refined, offset) -> bool:
        """Whether the grey levels at the cell centres of the square with
        ideal corners ``refined`` (region pixels) correlate with the
        marker's cells (black border and data bits) by at least
        ``_CELL_CORRELATION``."""
        n = self.marker_config.cells
        square = np.array([[0, 0], [n, 0], [n, n], [0, n]], dtype=np.float32)
        H = cv2.getPerspectiveTransform(square, refined.astype(np.float32))
        centres = cv2.perspectiveTransform(self._cell_centres, H).reshape(-1, 2)
        if self._undistort is not None:
            centres = self.calibration.distort(centres + offset) - offset
        h, w = region.shape
        if (
            centres.min() < 0
            or centres[:, 0].max() >= w - 1
            or centres[:, 1].max() >= h - 1
        ):
            return False
        levels = _bilinear(region.astype(float), centres[:, 0], centres[:, 1])
        if levels.std() < 1e-6:
            return False
        r = np.corrcoef(levels, self._cell_bits)[0, 1]
        return bool(r >= self._CELL_CORRELATION)

    def _predict(self, corners_state, frame: int):
        """Frame corners expected in ``frame`` from the last two detections
        (constant image velocity), or None if the last one is more than
        ``_TRACK_FRAMES`` frames old."""
        last = corners_state[0]
        if last < 0 or frame - last > self._TRACK_FRAMES:
            return None
        c_last = corners_state[1:9].reshape(4, 2)
        prev = corners_state[9]
        if prev < 0 or last - prev > self._TRACK_FRAMES:
            return c_last
        velocity = (c_last - corners_state[10:18].reshape(4, 2)) / (last - prev)
        return c_last + velocity * (frame - last)

    def _capture(self, context, discrete_state):
        t = context.get_time()
        counts = discrete_state.get_mutable_vector(
            self._count_index
        ).get_mutable_value()
        track = discrete_state.get_mutable_vector(self._track_index).get_mutable_value()
        corners_state = discrete_state.get_mutable_vector(
            self._corners_index
        ).get_mutable_value()
        frame = int(counts[_COUNT_FRAMES])
        counts[_COUNT_FRAMES] += 1
        pose = None
        if self.faults.frame_lost(frame, t):
            counts[_COUNT_LOST] += 1
        else:
            t0 = time.perf_counter()
            rgba = self._image_port.Eval(context).data
            origin = (
                self._window_port.Eval(context)[:2]
                if self._window_port.HasValue(context)
                else (0, 0)
            )
            render = time.perf_counter() - t0
            predicted = self._predict(corners_state, frame)
            pose, centre, frame_corners, tracked, detect, estimate = self._measure(
                rgba, track, predicted, origin
            )
            self._record_time(render, detect, estimate)
            if pose is None:
                track[0] = 0.0
            else:
                counts[_COUNT_DETECTED] += 1
                counts[_COUNT_TRACKED] += tracked
                pose[2] = track[3] + wrap_angle(pose[2] - track[3])
                track[:] = (1.0, centre[0], centre[1], pose[2])
                corners_state[9:18] = corners_state[0:9]
                corners_state[0] = frame
                corners_state[1:9] = frame_corners.ravel()
        discrete_state.get_mutable_vector(self._request_index).SetFromVector(
            self._window_request(corners_state, frame + 1)
        )
        fifo = discrete_state.get_mutable_vector(self._fifo_index).get_mutable_value()
        entry = fifo[(frame % self._fifo_capacity) * _ENTRY :][:_ENTRY]
        entry[0] = t
        if pose is None:
            entry[1:4] = np.nan
            entry[4] = 0.0
        else:
            entry[1:4] = pose
            entry[4] = 1.0

    def _release(self, context, discrete_state):
        due = context.get_time() - self.latency_s + self._time_tol
        fifo = (
            discrete_state.get_vector(self._fifo_index).get_value().reshape(-1, _ENTRY)
        )
        stamp = discrete_state.get_mutable_vector(
            self._timestamp_index
        ).get_mutable_value()
        best = -1
        for k in range(self._fifo_capacity):
            tk = fifo[k, 0]
            if stamp[0] < tk <= due and (best < 0 or tk > fifo[best, 0]):
                best = k
        if best < 0:
            return
        stamp[0] = fifo[best, 0]
        valid = discrete_state.get_mutable_vector(self._valid_index).get_mutable_value()
        if fifo[best, 4] > 0.5:
            discrete_state.get_mutable_vector(self._pose_index).SetFromVector(
                fifo[best, 1:4]
            )
            valid[0] = 1.0
        else:
            valid[0] = 0.0

    def _on_capture(self, context, discrete_state):
        self._capture(context, discrete_state)
        return EventStatus.Succeeded()

    def _on_release(self, context, discrete_state):
        self._release(context, discrete_state)
        return EventStatus.Succeeded()

    def _on_capture_and_release(self, context, discrete_state):
        self._capture(context, discrete_state)
        self._release(context, discrete_state)
        return EventStatus.Succeeded()
