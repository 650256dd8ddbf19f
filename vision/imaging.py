"""What a real ceiling camera does to the rendered frame, and the calibration
the estimator works with.

The renderer draws a perfect pinhole image. :class:`ImagingModel` turns it
into the frame a real camera delivers, in the order light meets them:

1. **Motion blur.** The robot moves during the exposure: the frame is the
   average of the rendered robot moved along its body velocity over the
   exposure time (the frame's time stamp is the middle of the exposure).
2. **Lens distortion.** Radial-tangential (OpenCV's "plumb bob": k1, k2, p1,
   p2, k3) around the true intrinsics, which are the rendering camera's.
3. **Optical blur.** A Gaussian point spread function on the sensor, on top
   of the renderer's own edge softness.
4. **Exposure and noise.** The rendered black and white map to
   ``black_level_dn`` and ``white_level_dn``; shot noise (variance
   proportional to the signal) and read noise are added, and the result is
   quantised to 8 bits. The sensor is monochrome: every enabled effect turns
   the frame into its luminance (the estimator works on grey anyway).

The estimator never sees the true lens or intrinsics. :func:`calibrate_camera`
draws, per run from the seed, what a lab's calibration would give: slightly
wrong focal lengths, principal point and distortion coefficients, then the
camera's pose from surveyed points on the marker plane seen through the true
camera (a planar pose fit with the wrong intrinsics, which absorbs most of
their error, as it does in a lab).

Presets: ``ideal`` (the perfect frames, exact calibration) and ``lab`` (the
default; a VGA-class USB ceiling camera, see vision/README.md for the camera
and the sources of each number). Every field overrides its preset.
"""

# No `from __future__ import annotations`: pydrake.common.yaml needs the
# field types of ImagingConfig at run time.
import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from systems.model.parameters import BODY_SIZE_M
from systems.model.validation import check

#: The presets. ``ideal``: the rendered frame as it is, exact calibration.
#: ``lab``: a VGA-class USB ceiling camera (sources in vision/README.md).
IMAGING_PRESETS = {
    "ideal": {
        "exposure_s": 0.0,
        "blur_sigma_px": 0.0,
        "distortion": [0.0, 0.0, 0.0, 0.0, 0.0],
        "white_level_dn": 255.0,
        "black_level_dn": 0.0,
        "read_noise_dn": 0.0,
        "shot_noise_dn": 0.0,
        "calibration_focal_sigma_px": 0.0,
        "calibration_center_sigma_px": 0.0,
        "calibration_distortion_sigma": [0.0, 0.0, 0.0, 0.0, 0.0],
        "calibration_pixel_sigma_px": 0.0,
        "calibration_survey_sigma_m": 0.0,
    },
    "lab": {
        "exposure_s": 0.008,
        "blur_sigma_px": 0.6,
        "distortion": [-0.36, 0.11, 0.001, 0.0005, 0.0],
        "white_level_dn": 220.0,
        "black_level_dn": 12.0,
        "read_noise_dn": 1.5,
        "shot_noise_dn": 3.5,
        "calibration_focal_sigma_px": 1.0,
        "calibration_center_sigma_px": 1.5,
        "calibration_distortion_sigma": [0.002, 0.001, 1e-4, 1e-4, 0.0],
        "calibration_pixel_sigma_px": 0.05,
        "calibration_survey_sigma_m": 0.0005,
    },
}

#: Fields of ImagingConfig that a preset fills when they are unset.
_PRESET_FIELDS = tuple(IMAGING_PRESETS["lab"])


@dataclass
class ImagingConfig:
    """The ceiling camera's imaging: a preset and overrides of its fields.

    Unset (None) fields take the value of ``preset`` ("ideal" or "lab");
    :meth:`resolved` returns the config with every field filled.

    - ``exposure_s``: exposure time [s]; the robot's motion during it blurs
      the frame (the time stamp is the middle of the exposure).
    - ``blur_sigma_px``: standard deviation [px] of the lens's Gaussian
      point spread function, beyond the renderer's own edge softness.
    - ``distortion``: the true lens's (k1, k2, p1, p2, k3), OpenCV's
      radial-tangential model about the rendering camera's intrinsics.
    - ``white_level_dn``, ``black_level_dn``: the 8-bit values [DN] that the
      rendered white (255) and black (0) come out as (exposure, flare and
      ink reflectance).
    - ``read_noise_dn``: read noise standard deviation [DN].
    - ``shot_noise_dn``: shot noise standard deviation at the white level
      [DN]; it scales with the square root of the signal.
    - ``calibration_focal_sigma_px``: standard deviation of the
      calibration's focal length error [px] (one error for fx and fy: square
      pixels, the aspect ratio fixed in the calibration).
    - ``calibration_center_sigma_px``: standard deviation of its cx and cy
      errors [px] (independent).
    - ``calibration_distortion_sigma``: standard deviations of the
      calibration's errors of (k1, k2, p1, p2, k3).
    - ``calibration_pixel_sigma_px``: image noise [px] of the surveyed points
      the camera's pose is calibrated with.
    - ``calibration_survey_sigma_m``: position error [m] of those points.
    - ``seed``: seeds the calibration draw and, with the frame index, the
      image noise (deterministic runs, safe under context clones).

    A plain (not frozen) dataclass, so that ``pydrake.common.yaml`` can load
    it; call :meth:`validate` after changing fields.
    """

    #: The imaging preset that fills the unset fields: "ideal" (the rendered
    #: frame as it is, exact calibration) or "lab" (a VGA-class USB ceiling
    #: camera, see vision/README.md).
    preset: str = "lab"
    exposure_s: float | None = None
    blur_sigma_px: float | None = None
    distortion: list[float] | None = None
    white_level_dn: float | None = None
    black_level_dn: float | None = None
    read_noise_dn: float | None = None
    shot_noise_dn: float | None = None
    calibration_focal_sigma_px: float | None = None
    calibration_center_sigma_px: float | None = None
    calibration_distortion_sigma: list[float] | None = None
    calibration_pixel_sigma_px: float | None = None
    calibration_survey_sigma_m: float | None = None
    seed: int = 0

    def __post_init__(self):
        self.validate()

    @classmethod
    def ideal(cls, **overrides) -> "ImagingConfig":
        return cls(preset="ideal", **overrides)

    @classmethod
    def lab(cls, **overrides) -> "ImagingConfig":
        return cls(preset="lab", **overrides)

    def value(self, name: str):
        """The field ``name``, or its preset's value when unset."""
        value = getattr(self, name)
        if value is None:
            value = IMAGING_PRESETS[self.preset][name]
        return list(value) if isinstance(value, list | tuple) else value

    def resolved(self) -> "ImagingConfig":
        """A copy with every preset field filled in."""
        return dataclasses.replace(
            self, **{name: self.value(name) for name in _PRESET_FIELDS}
        )

    def scaled(self, blur: float = 1.0, noise: float = 1.0) -> "ImagingConfig":
        """The same camera with the blur (lens PSF and exposure time) and the
        noise (read and shot) multiplied by the given factors."""
        return dataclasses.replace(
            self,
            blur_sigma_px=blur * self.value("blur_sigma_px"),
            exposure_s=blur * self.value("exposure_s"),
            read_noise_dn=noise * self.value("read_noise_dn"),
            shot_noise_dn=noise * self.value("shot_noise_dn"),
        )

    @property
    def changes_image(self) -> bool:
        """Whether the frame differs from the rendered one (else it passes
        through unchanged)."""
        r = self.resolved()
        return bool(
            r.exposure_s > 0
            or r.blur_sigma_px > 0
            or any(r.distortion)
            or r.white_level_dn != 255.0
            or r.black_level_dn != 0.0
            or r.read_noise_dn > 0
            or r.shot_noise_dn > 0
        )

    @property
    def exact_calibration(self) -> bool:
        """Whether the estimator gets the true camera (no calibration error)."""
        r = self.resolved()
        return not (
            r.calibration_focal_sigma_px
            or r.calibration_center_sigma_px
            or any(r.calibration_distortion_sigma)
            or r.calibration_pixel_sigma_px
            or r.calibration_survey_sigma_m
        )

    def validate(self) -> "ImagingConfig":
        if self.preset not in IMAGING_PRESETS:
            raise ValueError(
                f"ImagingConfig.preset = {self.preset!r} is invalid: must be "
                f"one of {', '.join(IMAGING_PRESETS)}"
            )

        def require(name, allowed, predicate):
            check(f"ImagingConfig.{name}", self.value(name), allowed, predicate)

        def require_list(name, allowed, predicate):
            values = self.value(name)
            if len(values) != 5:
                raise ValueError(
                    f"ImagingConfig.{name} = {values!r} is invalid: must be "
                    "five values (k1, k2, p1, p2, k3)"
                )
            for v in values:
                check(f"ImagingConfig.{name}", v, allowed, predicate)

        require("exposure_s", "in [0, 0.5] s", lambda v: 0.0 <= v <= 0.5)
        require("blur_sigma_px", "in [0, 20] px", lambda v: 0.0 <= v <= 20.0)
        require_list("distortion", "in [-5, 5]", lambda v: abs(v) <= 5.0)
        require("white_level_dn", "in (0, 255] DN", lambda v: 0.0 < v <= 255.0)
        white = self.value("white_level_dn")
        require(
            "black_level_dn",
            f"in [0, white_level_dn = {white:g}) DN",
            lambda v: 0.0 <= v < white,
        )
        for name in ("read_noise_dn", "shot_noise_dn"):
            require(name, "in [0, 100] DN", lambda v: 0.0 <= v <= 100.0)
        for name in ("calibration_focal_sigma_px", "calibration_center_sigma_px"):
            require(name, "in [0, 50] px", lambda v: 0.0 <= v <= 50.0)
        require_list(
            "calibration_distortion_sigma", "in [0, 1]", lambda v: 0.0 <= v <= 1.0
        )
        require("calibration_pixel_sigma_px", "in [0, 5] px", lambda v: 0.0 <= v <= 5.0)
        require(
            "calibration_survey_sigma_m",
            "in [0, 0.1] m",
            lambda v: 0.0 <= v <= 0.1,
        )
        check(
            "ImagingConfig.seed",
            self.seed,
            "an integer >= 0",
            lambda v: isinstance(v, int | np.integer) and v >= 0,
        )
        return self


# --------------------------------------------------------------------------
# The lens model: distortion of pixel coordinates and its inverse.
# --------------------------------------------------------------------------


def _distort_normalized(x, y, D):
    k1, k2, p1, p2, k3 = (float(c) for c in D)
    # The constants as 0-d arrays (see undistort_pixels).
    one, two = np.array(1.0), np.array(2.0)
    two_p1, two_p2 = np.array(2.0 * p1), np.array(2.0 * p2)
    k1, k2, p1, p2, k3 = (np.array(c) for c in (k1, k2, p1, p2, k3))
    r2 = x * x + y * y
    radial = one + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + two_p1 * x * y + p2 * (r2 + two * x * x)
    yd = y * radial + p1 * (r2 + two * y * y) + two_p2 * x * y
    return xd, yd


def distort_pixels(pixels, K, distortion) -> np.ndarray:
    """Where the lens puts ideal (pinhole) pixels ``pixels`` (N, 2) of a
    camera with intrinsics ``K``: OpenCV's radial-tangential model
    (``cv2.projectPoints``) with ``distortion`` = (k1, k2, p1, p2, k3)."""
    p = np.asarray(pixels, dtype=float).reshape(-1, 2)
    x = (p[:, 0] - K[0, 2]) / K[0, 0]
    y = (p[:, 1] - K[1, 2]) / K[1, 1]
    xd, yd = _distort_normalized(x, y, np.asarray(distortion, dtype=float))
    return np.column_stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]])


def undistort_pixels(pixels, K, distortion, *, iterations: int = 20) -> np.ndarray:
    """The ideal (pinhole) pixels that the lens maps to ``pixels`` (N, 2):
    the inverse of :func:`distort_pixels`, by Newton's method on the
    analytic Jacobian (converged to about 1e-12 px within the image of any
    monotonic lens; OpenCV's ``undistortPoints`` stops after 5 fixed-point
    steps by default)."""
    p = np.asarray(pixels, dtype=float).reshape(-1, 2)
    D = np.asarray(distortion, dtype=float)
    xd = (p[:, 0] - K[0, 2]) / K[0, 0]
    yd = (p[:, 1] - K[1, 2]) / K[1, 1]
    if not np.any(D):
        return p.copy()
    k1, k2, p1, p2, k3 = D.tolist()
    # The constants as 0-d arrays: numpy multiplies an array by one of those
    # almost twice as fast as by a Python float (the same arithmetic).
    one, two = np.array(1.0), np.array(2.0)
    two_k2, three_k3 = np.array(2.0 * k2), np.array(3.0 * k3)
    two_p1, two_p2 = np.array(2.0 * p1), np.array(2.0 * p2)
    six_p1, six_p2 = np.array(6.0 * p1), np.array(6.0 * p2)
    k1, k2, p1, p2, k3 = (np.array(c) for c in (k1, k2, p1, p2, k3))
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        # _distort_normalized and its Jacobian, sharing the terms (the
        # Jacobian is symmetric: d xd / dy = d yd / dx).
        xx, yy, xy = x * x, y * y, x * y
        r2 = xx + yy
        radial = one + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (two_k2 + three_k3 * r2)  # d radial / d r2
        xx2, yy2 = two * xx, two * yy
        ex = x * radial + two_p1 * xy + p2 * (r2 + xx2) - xd
        ey = y * radial + p1 * (r2 + yy2) + two_p2 * xy - yd
        j11 = radial + xx2 * dradial + two_p1 * y + six_p2 * x
        j12 = two * xy * dradial + two_p1 * x + two_p2 * y
        j22 = radial + yy2 * dradial + six_p1 * y + two_p2 * x
        det = j11 * j22 - j12 * j12
        dx = (j22 * ex - j12 * ey) / det
        dy = (j11 * ey - j12 * ex) / det
        x -= dx
        y -= dy
        # Quadratic convergence: a step below 1e-14 (4e-12 px with the
        # default camera) leaves rounding only (a tighter test never ends).
        if max(np.abs(dx).max(), np.abs(dy).max()) < 1e-14:
            break
    return np.column_stack([K[0, 0] * x + K[0, 2], K[1, 1] * y + K[1, 2]])


@lru_cache(maxsize=8)
def _distortion_maps(width, height, K_bytes, D_bytes):
    """Float32 maps for ``cv2.remap``: for every pixel of the distorted
    frame, the pixel of the rendered (pinhole) frame it sees."""
    K = np.frombuffer(K_bytes).reshape(3, 3)
    D = np.frombuffer(D_bytes)
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    ideal = undistort_pixels(np.column_stack([u.ravel(), v.ravel()]), K, D)
    map_u = ideal[:, 0].reshape(height, width).astype(np.float32)
    map_v = ideal[:, 1].reshape(height, width).astype(np.float32)
    return map_u, map_v


#: Extra rendered pixels around what the distortion remap reads of a window:
#: the cubic interpolation's support (2 px) and the motion blur's cubic
#: warps, which sample up to half the exposure's travel (0.7 px at the
#: scenarios' top speed; 2 px allow 3 px of travel) plus 2 px away.
_RENDER_MARGIN_PX = 4
#: The rendered window's sizes are multiples of this [px].
_RENDER_QUANTUM_PX = 16


def blur_margin_px(imaging: "ImagingConfig") -> int:
    """Pixels around a window that the optical blur reads: OpenCV's Gaussian
    kernel for float images has radius round(4 sigma) (size 8 sigma + 1)."""
    sigma = imaging.value("blur_sigma_px")
    return int(math.ceil(4.0 * sigma)) + 1 if sigma > 0.0 else 0


def render_window(camera_config, imaging: "ImagingConfig", window) -> tuple:
    """The window (u0, v0, u1, v1) of the rendered (pinhole) frame that the
    imaging needs to make the sensor window ``window`` (u0, v0, u1, v1,
    frame pixels, end exclusive): the window grown by the optical blur's
    kernel, mapped through the true lens (the bounding box of the
    distortion remap over it) and grown by :data:`_RENDER_MARGIN_PX`, within
    the frame."""
    return RenderWindows(camera_config, imaging)(window)


class RenderWindows:
    """:func:`render_window` for one camera and imaging, called per frame:
    the frame size, the blur margin and the lens's remap maps are looked up
    once."""

    def __init__(self, camera_config, imaging: "ImagingConfig"):
        self._size = (camera_config.width, camera_config.height)
        self._blur_margin = blur_margin_px(imaging)
        D = np.asarray(imaging.value("distortion"), dtype=float)
        self._maps = (
            _distortion_maps(
                *self._size, camera_config.intrinsic_matrix().tobytes(), D.tobytes()
            )
            if np.any(D)
            else None
        )

    def __call__(self, window) -> tuple:
        """:func:`render_window` of the sensor window ``window``."""
        w, h = self._size
        b = self._blur_margin
        u0, v0 = max(0, int(window[0]) - b), max(0, int(window[1]) - b)
        u1, v1 = min(w, int(window[2]) + b), min(h, int(window[3]) + b)
        if self._maps is not None:
            map_u, map_v = self._maps
            mu, mv = map_u[v0:v1, u0:u1], map_v[v0:v1, u0:u1]
            # What lies beyond the rendered frame is its border, replicated.
            u0 = min(max(math.floor(float(mu.min())), 0), w - 1)
            u1 = max(min(math.ceil(float(mu.max())) + 1, w), u0 + 1)
            v0 = min(max(math.floor(float(mv.min())), 0), h - 1)
            v1 = max(min(math.ceil(float(mv.max())) + 1, h), v0 + 1)
        m = _RENDER_MARGIN_PX
        u0, v0, u1, v1 = max(0, u0 - m), max(0, v0 - m), min(w, u1 + m), min(h, v1 + m)
        # Sizes rounded up to _RENDER_QUANTUM_PX: the renderer resizes its
        # buffers when the size changes, which costs about 0.1 ms.
        q = _RENDER_QUANTUM_PX
        u0, u1 = _grow(u0, u1, -(-(u1 - u0) // q) * q, w)
        v0, v1 = _grow(v0, v1, -(-(v1 - v0) // q) * q, h)
        return (u0, v0, u1, v1)


def _grow(lo: int, hi: int, size: int, limit: int) -> tuple:
    """[lo, hi) grown about its middle to ``size`` within [0, limit)."""
    if size >= limit:
        return 0, limit
    lo = max(0, min(limit - size, lo - (size - (hi - lo)) // 2))
    return lo, lo + size


def _mix64(x: int) -> int:
    """SplitMix64's finaliser: a cheap, well-mixed 64-bit hash."""
    x = (x + 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return x ^ (x >> 31)


# --------------------------------------------------------------------------
# Calibration.
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraCalibration:
    """The camera as the estimator knows it: intrinsics ``K`` (OpenCV
    convention), lens ``distortion`` (k1, k2, p1, p2, k3) and pose ``X_WC``
    (Drake camera frame)."""

    K: np.ndarray
    distortion: np.ndarray
    X_WC: RigidTransform

    @classmethod
    def exact(cls, camera_config, distortion=(0.0,) * 5) -> "CameraCalibration":
        """The true camera: the rendering camera's intrinsics and pose."""
        return cls(
            camera_config.intrinsic_matrix(),
            np.asarray(distortion, dtype=float),
            camera_config.X_WC(),
        )

    @property
    def distorted(self) -> bool:
        return bool(np.any(self.distortion))

    def undistort(self, pixels) -> np.ndarray:
        """Ideal pixels (in ``K``) of the frame's pixels (N, 2)."""
        return undistort_pixels(pixels, self.K, self.distortion)

    def distort(self, pixels) -> np.ndarray:
        return distort_pixels(pixels, self.K, self.distortion)

    def project(self, points_W) -> np.ndarray:
        """Frame pixels (N, 2) of world points (N, 3) through this camera."""
        p_C = self.X_WC.inverse().multiply(np.asarray(points_W, dtype=float).T).T
        ideal = p_C[:, :2] / p_C[:, 2:3] * [self.K[0, 0], self.K[1, 1]]
        return self.distort(ideal + [self.K[0, 2], self.K[1, 2]])


def calibration_points(plane_z_m: float, spacing_m: float = 0.9, radius_m=2.2):
    """The surveyed points the camera pose is calibrated with: a square grid
    (``spacing_m``) on the marker plane within ``radius_m`` of the origin
    (21 points by default; the robot's marker placed on surveyed floor
    marks)."""
    k = np.arange(
        -math.floor(radius_m / spacing_m), math.floor(radius_m / spacing_m) + 1
    )
    x, y = np.meshgrid(k * spacing_m, k * spacing_m)
    keep = np.hypot(x, y) <= radius_m + 1e-9
    return np.column_stack([x[keep], y[keep], np.full(keep.sum(), plane_z_m)])


def calibrate_camera(
    camera_config, imaging: ImagingConfig, plane_z_m: float
) -> "CameraCalibration":
    """What a lab's calibration of this camera gives, drawn from
    ``imaging.seed``.

    Intrinsic calibration: the true fx, fy, cx, cy and distortion plus
    Gaussian errors of the configured standard deviations. Extrinsic
    calibration: the camera pose that best maps the surveyed points
    (:func:`calibration_points`, each off by the survey error) onto where
    the true camera sees them (plus image noise), solved with the wrong
    intrinsics (``cv2.solvePnP``). A pose fitted on the marker plane takes
    up most of the intrinsic error there: a principal point offset becomes
    a slight tilt, a focal length error a height error. Without calibration
    errors this is the true camera, exactly.
    """
    imaging = imaging.resolved()
    true_distortion = np.asarray(imaging.distortion, dtype=float)
    if imaging.exact_calibration:
        return CameraCalibration.exact(camera_config, true_distortion)
    rng = np.random.default_rng([int(imaging.seed), 0x43414C])  # "CAL"
    K_true = camera_config.intrinsic_matrix()
    K = K_true.copy()
    # Square pixels: the calibration fixes the aspect ratio
    # (CALIB_FIX_ASPECT_RATIO), so fx and fy share one error.
    focal_error = imaging.calibration_focal_sigma_px * rng.standard_normal()
    K[0, 0] += focal_error
    K[1, 1] += focal_error * K_true[1, 1] / K_true[0, 0]
    K[0, 2] += imaging.calibration_center_sigma_px * rng.standard_normal()
    K[1, 2] += imaging.calibration_center_sigma_px * rng.standard_normal()
    distortion = true_distortion + np.asarray(
        imaging.calibration_distortion_sigma
    ) * rng.standard_normal(5)
    truth = CameraCalibration.exact(camera_config, true_distortion)
    points = calibration_points(plane_z_m)
    seen = truth.project(points)
    seen += imaging.calibration_pixel_sigma_px * rng.standard_normal(seen.shape)
    surveyed = points.copy()
    surveyed[:, :2] += imaging.calibration_survey_sigma_m * rng.standard_normal(
        (len(points), 2)
    )
    ok, rvec, tvec = cv2.solvePnP(
        surveyed, seen, K, distortion, flags=cv2.SOLVEPNP_ITERATIVE
    )
    if not ok:
        raise RuntimeError("calibrate_camera: solvePnP found no camera pose")
    X_CW = RigidTransform(RotationMatrix(cv2.Rodrigues(rvec)[0]), tvec.ravel())
    return CameraCalibration(K, distortion, X_CW.inverse())


# --------------------------------------------------------------------------
# The Drake system.
# --------------------------------------------------------------------------


class ImagingModel(LeafSystem):
    """The real camera between the renderer and the estimator.

    .. pydrake_system::

        name: ImagingModel
        input_ports:
        - color_image
        - window (optional)
        - pose (optional)
        - body_velocity (optional)
        output_ports:
        - color_image
        - window

    - ``color_image`` in (abstract ``ImageRgba8U``): the rendered (pinhole)
      frame, or with ``window`` the rendered window of it.
    - ``window`` in (8): the sensor window to deliver (u0, v0, u1, v1, frame
      pixels, end exclusive) and the rendered window the input image is
      (u0, v0, u1, v1 of the pinhole frame; see :func:`render_window`), from
      :class:`~vision.roi_camera.WindowRenderCamera`. Without it both are
      the whole frame.
    - ``pose`` (3), ``body_velocity`` (3): the robot's true pose (x, y,
      theta) and body velocity (ux, uy, w), for the motion blur during the
      exposure. Without both there is no motion blur.
    - ``color_image`` out: the frame (or its sensor window) the camera
      delivers (see :mod:`vision.imaging` for the steps). With no effect
      enabled (the ``ideal`` preset) it is the rendered frame, unchanged.
    - ``window`` out (4): the sensor window of ``color_image`` (u0, v0, u1,
      v1, frame pixels).

    Every step works in the frame's absolute pixel coordinates, so a window
    is the same as that part of a whole frame: the lens remap is the
    frame's (a slice of it), the blur reads a margin around the window, and
    the noise is drawn per 64 x 64 px tile of the sensor, keyed by (``seed``,
    frame index round(t / ``period_s``), tile). A run is deterministic and
    the same under context clones and resets. This system is the physics
    of the camera: it reads the ground truth, and only the frame leaves it.
    """

    #: Sub-frames per pixel of motion during the exposure (1/4 px apart, fine
    #: against the optical blur), at most 33 (8 px of motion; beyond, the
    #: sub-frames spread out).
    _SUBFRAMES_PER_PX = 4.0
    _MAX_SUBFRAMES = 33
    #: Side of the sensor's noise tiles [px].
    _NOISE_TILE = 64

    def __init__(
        self,
        camera_config,
        imaging: ImagingConfig | None = None,
        plane_z_m: float = 0.0,
        *,
        period_s: float | None = None,
    ):
        super().__init__()
        self.camera_config = camera_config
        self.imaging = (imaging or ImagingConfig()).resolved()
        self.period_s = float(period_s or camera_config.period_s)
        w, h = camera_config.width, camera_config.height
        self._full = (0, 0, w, h)
        self._changes_image = self.imaging.changes_image
        self._blur_margin = blur_margin_px(self.imaging)
        # The exposure's and the noise's factors (float32 0-d arrays: numpy
        # multiplies an array by one of those faster than by a scalar).
        r = self.imaging
        self._gain = np.array((r.white_level_dn - r.black_level_dn) / 255.0, np.float32)
        self._black = np.array(r.black_level_dn, np.float32)
        self._shot_factor = np.array(r.shot_noise_dn**2 / r.white_level_dn, np.float32)
        self._read_variance = np.array(r.read_noise_dn**2, np.float32)
        K = camera_config.intrinsic_matrix()
        D = np.asarray(self.imaging.distortion, dtype=float)
        self._maps = (
            _distortion_maps(w, h, K.tobytes(), D.tobytes()) if np.any(D) else None
        )
        # Marker plane -> pixels of the rendered frame is affine for a camera
        # that looks straight down: p = A (x, y) + b.
        origin, ex, ey = _project_pinhole(
            camera_config,
            np.array([[0, 0, plane_z_m], [1, 0, plane_z_m], [0, 1, plane_z_m]]),
        )
        self._A = np.column_stack([ex - origin, ey - origin])
        self._b = origin
        self._A_inv = np.linalg.inv(self._A)
        # The robot's footprint: the body's half diagonal.
        radius_m = 0.5 * math.hypot(BODY_SIZE_M[0], BODY_SIZE_M[1])
        self._robot_radius_px = radius_m * float(np.sqrt(abs(np.linalg.det(self._A))))

        self._image_port = self.DeclareAbstractInputPort(
            "color_image", AbstractValue.Make(ImageRgba8U(w, h))
        )
        self._window_port = self.DeclareVectorInputPort("window", 8)
        self._pose_port = self.DeclareVectorInputPort("pose", 3)
        self._velocity_port = self.DeclareVectorInputPort("body_velocity", 3)
        self.DeclareAbstractOutputPort(
            "color_image",
            lambda: AbstractValue.Make(ImageRgba8U(w, h)),
            self._calc_image,
            prerequisites_of_calc={
                self.time_ticket(),
                self._image_port.ticket(),
                self._window_port.ticket(),
                self._pose_port.ticket(),
                self._velocity_port.ticket(),
            },
        )
        self.DeclareVectorOutputPort(
            "window",
            4,
            self._calc_window,
            prerequisites_of_calc={self._window_port.ticket()},
        )

    def frame_index(self, t: float) -> int:
        return int(round(t / self.period_s))

    def _windows(self, context):
        """(sensor window, rendered window) as int tuples (u0, v0, u1, v1)."""
        if not self._window_port.HasValue(context):
            return self._full, self._full
        v = self._window_port.Eval(context)
        return (
            (int(v[0]), int(v[1]), int(v[2]), int(v[3])),
            (int(v[4]), int(v[5]), int(v[6]), int(v[7])),
        )

    def _calc_window(self, context, output):
        output.SetFromVector(self._windows(context)[0])

    def _calc_image(self, context, output):
        rendered = self._image_port.Eval(context).data
        window, rendered_window = self._windows(context)
        if rendered_window == self._full and rendered.shape[:2] != (
            self._full[3],
            self._full[2],
        ):
            # A whole image of another size (no window input).
            rendered_window = window = (0, 0, rendered.shape[1], rendered.shape[0])
        image = output.get_mutable_value()
        size = (window[2] - window[0], window[3] - window[1])
        if (image.width(), image.height()) != size:
            image.resize(*size)
        if not self._changes_image:
            u0, v0 = window[0] - rendered_window[0], window[1] - rendered_window[1]
            image.mutable_data[...] = rendered[v0 : v0 + size[1], u0 : u0 + size[0]]
            return
        motion = None
        if self._pose_port.HasValue(context) and self._velocity_port.HasValue(context):
            motion = (self._pose_port.Eval(context), self._velocity_port.Eval(context))
        frame = self.apply_window(
            rendered,
            self.frame_index(context.get_time()),
            motion,
            window=window,
            rendered_window=rendered_window,
        )
        cv2.cvtColor(frame, cv2.COLOR_GRAY2RGBA, dst=image.mutable_data)

    def apply(self, rgba: np.ndarray, frame_index: int, motion=None) -> np.ndarray:
        """The camera's grey frame (uint8, H x W) of a rendered RGBA frame.

        ``motion``: (pose, body_velocity) of the robot, or None for no motion
        blur. The noise is keyed by (seed, ``frame_index``)."""
        full = (0, 0, rgba.shape[1], rgba.shape[0])
        return self.apply_window(rgba, frame_index, motion, full, full)

    def apply_window(
        self, rgba, frame_index: int, motion=None, window=None, rendered_window=None
    ) -> np.ndarray:
        """The sensor window ``window`` (u0, v0, u1, v1, frame pixels) of the
        camera's grey frame, from the rendered window ``rendered_window``
        ``rgba`` (which must cover :func:`render_window` of ``window``)."""
        r = self.imaging
        su0, sv0, su1, sv1 = window or self._full
        ru0, rv0, _, _ = rendered_window or self._full
        fw, fh = self._full[2], self._full[3]
        gray = cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY).astype(np.float32)
        if motion is not None and r.exposure_s > 0.0:
            self._motion_blur(gray, *motion, origin=(ru0, rv0))
        # The window grown by the blur kernel (clipped to the frame).
        b = self._blur_margin
        eu0, ev0 = max(0, su0 - b), max(0, sv0 - b)
        eu1, ev1 = min(fw, su1 + b), min(fh, sv1 + b)
        if self._maps is not None:
            map_u, map_v = self._maps
            if (eu0, ev0, eu1, ev1) != (0, 0, fw, fh) or ru0 or rv0:
                map_u = map_u[ev0:ev1, eu0:eu1] - np.float32(ru0)
                map_v = map_v[ev0:ev1, eu0:eu1] - np.float32(rv0)
            gray = cv2.remap(
                gray,
                map_u,
                map_v,
                interpolation=cv2.INTER_CUBIC,
                borderMode=cv2.BORDER_REPLICATE,
            )
        else:
            gray = gray[ev0 - rv0 : ev1 - rv0, eu0 - ru0 : eu1 - ru0]
        if r.blur_sigma_px > 0.0:
            gray = cv2.GaussianBlur(gray, (0, 0), r.blur_sigma_px)
        gray = gray[sv0 - ev0 : sv1 - ev0, su0 - eu0 : su1 - eu0]
        # Exposure: rendered black and white -> black_level_dn, white_level_dn.
        signal = gray * self._gain
        signal += self._black
        if r.read_noise_dn > 0.0 or r.shot_noise_dn > 0.0:
            # Shot noise variance grows with the signal (Poisson in the
            # electrons): shot_noise_dn**2 at the white level.
            variance = np.maximum(signal, 0.0)
            variance *= self._shot_factor
            variance += self._read_variance
            deviation = np.sqrt(variance, out=variance)
            deviation *= self._noise(frame_index, (su0, sv0, su1, sv1))
            signal += deviation
        np.rint(signal, out=signal)
        np.clip(signal, 0.0, 255.0, out=signal)
        return signal.astype(np.uint8)

    def _noise(self, frame_index: int, window) -> np.ndarray:
        """Standard normal noise (float32) of the sensor window: per
        ``_NOISE_TILE`` square tile of the sensor, from OpenCV's generator
        seeded by (seed, frame index, tile), so any window of a frame sees
        the same noise at the same pixel."""
        T = self._NOISE_TILE
        u0, v0, u1, v1 = window
        i0, i1 = u0 // T, (u1 - 1) // T + 1
        j0, j1 = v0 // T, (v1 - 1) // T + 1
        noise = np.empty(((j1 - j0) * T, (i1 - i0) * T), dtype=np.float32)
        base = self._noise_seed(frame_index)
        for j in range(j0, j1):
            row = _mix64(base ^ (j << 20))
            # The generator fills a tile row by row: the rows of the tile
            # down to the window's last one are the whole tile's (the rows
            # above the window are drawn too, to advance the generator).
            rows = min(T, v1 - j * T)
            for i in range(i0, i1):
                cv2.setRNGSeed(_mix64(row ^ i) & 0x7FFFFFFF)
                tile = noise[(j - j0) * T :, (i - i0) * T :][:rows, :T]
                cv2.randn(tile, 0.0, 1.0)
        return noise[v0 - j0 * T : v1 - j0 * T, u0 - i0 * T : u1 - i0 * T]

    def _noise_seed(self, frame_index: int) -> int:
        """A 63-bit seed from (seed, frame index)."""
        state = np.random.SeedSequence([int(self.imaging.seed), int(frame_index)])
        return int(state.generate_state(1, np.uint64)[0] & 0x7FFFFFFFFFFFFFFF)

    def _motion_blur(self, gray: np.ndarray, pose, velocity, origin=(0, 0)) -> None:
        """Average of the robot's region moved along its velocity over the
        exposure (in place). The robot's top is the marker plane, which the
        camera images by the affine map A (x, y) + b: a planar rigid motion
        of the robot is the affine image motion A R A^-1 about its centre.
        ``gray`` is the rendered window whose top-left pixel is ``origin``
        of the frame."""
        x, y, theta = (float(v) for v in pose)
        ux, uy, w = (float(v) for v in velocity)
        c, s = math.cos(theta), math.sin(theta)
        v_px = self._A @ np.array([c * ux - s * uy, s * ux + c * uy])
        exposure = self.imaging.exposure_s
        travel = (math.hypot(*v_px) + abs(w) * self._robot_radius_px) * exposure
        if travel < 0.02:
            return
        n = int(
            min(self._MAX_SUBFRAMES, math.ceil(travel * self._SUBFRAMES_PER_PX) + 1)
        )
        centre = self._A @ np.array([x, y]) + self._b - np.asarray(origin, float)
        half = int(math.ceil(self._robot_radius_px + 0.5 * travel + 3.0))
        h, wd = gray.shape
        u0, v0 = max(0, int(centre[0]) - half), max(0, int(centre[1]) - half)
        u1, v1 = min(wd, int(centre[0]) + half + 1), min(h, int(centre[1]) + half + 1)
        if u1 - u0 < 2 or v1 - v0 < 2:
            return
        region = gray[v0:v1, u0:u1]
        offset = np.array([u0, v0], dtype=float)
        from_centre = offset - centre
        total = np.zeros_like(region)
        M = np.empty((2, 3))
        for k in range(n):
            dt = exposure * ((k + 0.5) / n - 0.5)
            cw, sw = math.cos(w * dt), math.sin(w * dt)
            L = self._A @ np.array([[cw, -sw], [sw, cw]]) @ self._A_inv
            # q' = L (q + offset - centre) + centre + v_px dt - offset
            M[:, :2] = L
            M[:, 2] = L @ from_centre + centre + v_px * dt - offset
            total += cv2.warpAffine(
                region,
                M,
                (region.shape[1], region.shape[0]),
                flags=cv2.INTER_CUBIC,
                borderMode=cv2.BORDER_REPLICATE,
            )
        np.divide(total, np.float32(n), out=region)


def _project_pinhole(camera_config, points_W) -> np.ndarray:
    """Rendered-frame pixels (N, 2) of world points (N, 3)."""
    return CameraCalibration.exact(camera_config).project(points_W)
