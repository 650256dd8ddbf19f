"""Render only a window of the ceiling camera's frame.

The marker covers a few thousand of the frame's 410,000 pixels, and the VTK
renderer costs about 35-45 ns a pixel whatever it draws, on top of about
0.5 ms a render (its passes, about 2.5 us per geometry in the scene, the
hand-off to its rasteriser threads): a 100 x 100 px window takes about 1 ms,
the whole frame 15 ms. The estimator asks for the sensor window it expects
the marker in (its ``window`` output: the predicted marker with margins, or
the whole frame to (re)acquire it); :class:`WindowRenderCamera` renders the
part of the pinhole frame that the camera's imaging needs for that window
(:func:`vision.imaging.render_window`: the window grown by the blur kernel,
through the lens, plus a margin), with a camera whose principal point is
shifted to the window.

    estimator.window -> WindowRenderCamera (+ SceneGraph query) -> ImagingModel
                     -> MarkerPoseEstimator (window image + its place)

The window camera (:func:`window_camera`): the full camera's intrinsics
with the principal point moved by the window's corner, so that every pixel
of the window is the pixel of the full frame at the same place. Drake 1.51.1's
``CameraInfo`` requires the principal point inside the image, which a window
away from the image centre does not contain; such a window is rendered by the
camera moved parallel to its image plane (by t = d Z / f for a principal
point moved by d px to the window's edge, Z the marker plane's depth). That
images the marker plane exactly like the full camera (a pure shift of the
principal point on that plane); only geometry at other heights moves, by
parallax (the body's vertical sides, seen by the real camera at an angle,
and the floor around the robot shift by up to a few pixels). The estimator
reads nothing but the marker plate.

The renderer takes a camera's size and projection on every render (it
resizes its buffers only when the size changes, about 0.1 ms; the rendered
windows' sizes are rounded up, see :func:`vision.imaging.render_window`), so
a window camera can be kept: :class:`WindowCameras` builds the camera of a
window size and principal point once; away from the image centre the
principal point is the window's corner whatever its place, and only the
pose changes.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    QueryObject,
    RenderCameraCore,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem, ValueProducer
from pydrake.systems.sensors import CameraInfo, ImageRgba8U

from vision.imaging import ImagingConfig, RenderWindows


def window_camera(camera_config, window, plane_z_m: float):
    """(ColorRenderCamera, X_WC) that render the window (u0, v0, u1, v1,
    pixels of the full frame, end exclusive) of the camera ``camera_config``:
    pixel (i, j) of the window image is pixel (u0 + i, v0 + j) of the full
    frame on the plane z = ``plane_z_m`` (and everywhere if the window
    contains the full camera's principal point)."""
    return WindowCameras(camera_config, plane_z_m)(window)


class WindowCameras:
    """:func:`window_camera` for one camera, called per frame: the camera's
    intrinsics and pose are read once, and the ``ColorRenderCamera`` of a
    window size and principal point is built once (the renderer reads a
    camera's intrinsics on every render; only the pose changes with the
    window's place, and away from the principal point only the pose)."""

    #: Window cameras kept (sizes times principal points in use).
    _CACHED_CAMERAS = 64

    def __init__(self, camera_config, plane_z_m: float):
        info = camera_config.camera_info()
        self._focal = (info.focal_x(), info.focal_y())
        self._center = (info.center_x(), info.center_y())
        self._depth = camera_config.height_m - plane_z_m
        self._X_WC = camera_config.X_WC()
        self._renderer = camera_config.renderer_name
        self._clipping = (camera_config.near_m, camera_config.far_m)
        self._camera = lru_cache(maxsize=self._CACHED_CAMERAS)(self._make_camera)

    def __call__(self, window):
        """(ColorRenderCamera, X_WC) of the window (see :func:`window_camera`)."""
        u0, v0, u1, v1 = (int(v) for v in window)
        width, height = u1 - u0, v1 - v0
        fx, fy = self._focal
        cx, cy = self._center[0] - u0, self._center[1] - v0
        # CameraInfo wants the principal point strictly inside the image.
        cx_in = min(max(cx, 0.5), width - 1.5)
        cy_in = min(max(cy, 0.5), height - 1.5)
        # Camera frame: X right (u), Y down (v), looking along Z at the plane.
        shift = RigidTransform(
            [(cx_in - cx) * self._depth / fx, (cy_in - cy) * self._depth / fy, 0.0]
        )
        return self._camera(width, height, cx_in, cy_in), self._X_WC @ shift

    def _make_camera(self, width, height, cx, cy) -> ColorRenderCamera:
        core = RenderCameraCore(
            self._renderer,
            CameraInfo(width, height, *self._focal, cx, cy),
            ClippingRange(*self._clipping),
            RigidTransform(),
        )
        return ColorRenderCamera(core, False)


class WindowRenderCamera(LeafSystem):
    """The ceiling camera rendering only the window the imaging needs.

    .. pydrake_system::

        name: WindowRenderCamera
        input_ports:
        - query_object
        - window (optional)
        output_ports:
        - color_image
        - window

    - ``query_object``: the SceneGraph's query output.
    - ``window`` in (4): the sensor window (u0, v0, u1, v1, frame pixels,
      end exclusive) the estimator asks for; without it, the whole frame.
    - ``color_image`` (``ImageRgba8U``): the rendered window of the pinhole
      frame, :func:`vision.imaging.render_window` of the sensor window.
    - ``window`` out (8): the sensor window (clipped to the frame) and the
      rendered window, for the :class:`~vision.imaging.ImagingModel`.

    ``camera_config``: the camera; ``imaging``: its imaging (the true lens
    and blur decide the rendered window); ``plane_z_m``: the marker plane,
    which a window camera images exactly (:func:`window_camera`);
    ``parent_frame``: the SceneGraph frame the camera pose is given in (the
    world frame).
    """

    def __init__(
        self,
        camera_config,
        imaging: ImagingConfig | None,
        plane_z_m: float,
        parent_frame,
    ):
        super().__init__()
        self.camera_config = camera_config
        self.imaging = (imaging or ImagingConfig()).resolved()
        self.plane_z_m = float(plane_z_m)
        self._parent = parent_frame
        self._cameras = WindowCameras(camera_config, self.plane_z_m)
        self._render_window = RenderWindows(camera_config, self.imaging)
        self._full = (0, 0, camera_config.width, camera_config.height)
        self._query_port = self.DeclareAbstractInputPort(
            "query_object", AbstractValue.Make(QueryObject())
        )
        self._request_port = self.DeclareVectorInputPort("window", 4)
        windows = self.DeclareCacheEntry(
            description="sensor and rendered windows",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make((self._full, self._full)),
                calc=self._calc_windows,
            ),
            prerequisites_of_calc={self._request_port.ticket()},
        )
        self._windows = windows
        self.DeclareAbstractOutputPort(
            "color_image",
            lambda: AbstractValue.Make(ImageRgba8U(*self._full[2:])),
            self._calc_image,
            prerequisites_of_calc={
                self._query_port.ticket(),
                windows.ticket(),
            },
        )
        self.DeclareVectorOutputPort(
            "window",
            8,
            self._calc_window,
            prerequisites_of_calc={windows.ticket()},
        )

    def query_object_input_port(self):
        return self._query_port

    def _calc_windows(self, context, value):
        w, h = self._full[2:]
        if self._request_port.HasValue(context):
            r = self._request_port.Eval(context)
            sensor = (
                max(0, int(r[0])),
                max(0, int(r[1])),
                min(w, int(r[2])),
                min(h, int(r[3])),
            )
            if sensor[2] - sensor[0] < 8 or sensor[3] - sensor[1] < 8:
                sensor = self._full
        else:
            sensor = self._full
        rendered = self._render_window(sensor)
        value.set_value((sensor, rendered))

    def _calc_window(self, context, output):
        sensor, rendered = self._windows.Eval(context)
        output.SetFromVector(np.array(sensor + rendered, dtype=float))

    def _calc_image(self, context, output):
        _, rendered = self._windows.Eval(context)
        query = self._query_port.Eval(context)
        camera, X_WC = self._cameras(rendered)
        image = query.RenderColorImage(camera, self._parent, X_WC)
        output.set_value(image)
