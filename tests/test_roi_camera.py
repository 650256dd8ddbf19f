"""Window (region-of-interest) rendering of the ceiling camera: the window
camera's geometry, the imaging of a window against the whole frame, ROI
against full-frame estimates, and reacquisition after an occlusion."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from vision.camera_loop import add_marker_camera
from vision.estimator import DetectionFaults
from vision.imaging import ImagingConfig, ImagingModel, render_window
from vision.marker import MarkerConfig
from vision.roi_camera import WindowCameras, window_camera
from vision.scene import CameraConfig, marker_plane_height_m


def _project(camera, X_WC, points_W):
    """Pixels of world points through a Drake ColorRenderCamera posed at
    X_WC, from its CameraInfo with the VTK render offset (the convention of
    CameraConfig.intrinsic_matrix)."""
    info = camera.core().intrinsics()
    offset = CameraConfig().render_offset_px
    p_C = X_WC.inverse().multiply(np.asarray(points_W, float).T).T
    u = info.focal_x() * p_C[:, 0] / p_C[:, 2] + info.center_x() + offset[0]
    v = info.focal_y() * p_C[:, 1] / p_C[:, 2] + info.center_y() + offset[1]
    return np.column_stack([u, v])


@pytest.mark.parametrize(
    "window",
    [(280, 290, 376, 386), (500, 40, 596, 136), (0, 520, 112, 640), (0, 0, 640, 640)],
)
def test_window_camera_is_the_full_camera_shifted_on_the_marker_plane(window):
    config = CameraConfig()
    z = marker_plane_height_m(MarkerConfig())
    camera, X_WC = window_camera(config, window, z)
    info = camera.core().intrinsics()
    assert (info.width(), info.height()) == (
        window[2] - window[0],
        window[3] - window[1],
    )
    full = CameraConfig().intrinsic_matrix()
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-2.5, 2.5, (20, 2)), np.full(20, z)])
    # Back-projection through the whole camera: pixels of the full frame.
    p_C = config.X_WC().inverse().multiply(points.T).T
    expected = p_C[:, :2] / p_C[:, 2:3] * [full[0, 0], full[1, 1]] + full[:2, 2]
    seen = _project(camera, X_WC, points) + window[:2]
    np.testing.assert_allclose(seen, expected, atol=1e-9)
    if window[0] <= full[0, 2] < window[2] and window[1] <= full[1, 2] < window[3]:
        # The window holds the principal point: a pure shift of the
        # intrinsics, the same camera pose, exact at every height.
        np.testing.assert_allclose(
            X_WC.GetAsMatrix4(), config.X_WC().GetAsMatrix4(), atol=1e-15
        )


def test_cached_window_cameras_render_as_cameras_built_for_the_window():
    """WindowCameras keeps the ColorRenderCamera of each window size and
    principal point: a window rendered through a kept camera (built for
    another window of that size) is the window rendered through a camera
    built for it, pixel for pixel."""
    config = CameraConfig()
    builder = DiagramBuilder()
    pose = builder.AddSystem(ConstantVectorSource([0.6, 0.4, 0.3]))
    handles = add_marker_camera(
        builder, pose.get_output_port(), config, velocity_filter=False
    )
    diagram = builder.Build()
    scene_graph = handles.scene_graph
    context = scene_graph.GetMyContextFromRoot(diagram.CreateDefaultContext())
    query = scene_graph.get_query_output_port().Eval(context)
    world = scene_graph.world_frame_id()
    z = handles.scene.marker_height_m
    cameras = WindowCameras(config, z)
    windows = [
        # Windows of a size on one side of the principal point (one camera),
        # around it (a camera per principal point), another size, the other
        # side.
        (340, 340, 436, 436),
        (344, 346, 440, 442),
        (272, 272, 368, 368),
        (276, 268, 372, 364),
        (340, 340, 452, 436),
        (100, 120, 196, 216),
    ]
    kept = {}
    for window in windows:
        camera, X_WC = cameras(window)
        fresh, X_fresh = window_camera(config, window, z)
        info, expected = camera.core().intrinsics(), fresh.core().intrinsics()
        key = (info.width(), info.height(), info.center_x(), info.center_y())
        assert kept.setdefault(key, camera) is camera
        assert key == (
            expected.width(),
            expected.height(),
            expected.center_x(),
            expected.center_y(),
        )
        np.testing.assert_array_equal(X_WC.GetAsMatrix4(), X_fresh.GetAsMatrix4())
        image = query.RenderColorImage(camera, world, X_WC).data
        np.testing.assert_array_equal(
            image, query.RenderColorImage(fresh, world, X_fresh).data
        )
    assert len(kept) == 5


def test_a_window_of_the_imaging_is_that_part_of_the_whole_frame():
    """Distortion, blur, motion blur and noise in absolute sensor
    coordinates: the imaging of a rendered window equals the same window of
    the imaged whole frame."""
    config = CameraConfig()
    z = marker_plane_height_m(MarkerConfig())
    model = ImagingModel(config, ImagingConfig(), z)
    rng = np.random.default_rng(3)
    # A smooth random scene with sharp steps (a marker-like pattern).
    coarse = rng.integers(0, 2, (80, 80)).astype(np.uint8) * 255
    gray = np.kron(coarse, np.ones((8, 8), np.uint8))
    rgba = np.dstack([gray, gray, gray, np.full_like(gray, 255)])
    motion = (np.array([1.2, -0.7, 0.4]), np.array([0.8, 0.1, 1.5]))
    whole = model.apply(rgba, 7, motion)
    for window in [(455, 300, 540, 385), (0, 0, 90, 90), (600, 560, 640, 640)]:
        rendered = render_window(config, model.imaging, window)
        u0, v0, u1, v1 = rendered
        part = model.apply_window(
            rgba[v0:v1, u0:u1], 7, motion, window=window, rendered_window=rendered
        )
        expected = whole[window[1] : window[3], window[0] : window[2]]
        assert part.shape == expected.shape
        diff = np.abs(part.astype(int) - expected.astype(int))
        assert diff.max() <= 1, window
        assert np.mean(diff > 0) < 1e-3, window


class _Circle(LeafSystem):
    """A pose (x, y, theta) on a circle of radius r at w rad/s."""

    def __init__(self, r=1.6, w=0.5):
        super().__init__()
        self._r, self._w = r, w
        self.DeclareVectorOutputPort("pose", 3, self._pose)
        self.DeclareVectorOutputPort("body_velocity", 3, self._velocity)

    def _pose(self, context, out):
        t = context.get_time()
        a = self._w * t
        out.SetFromVector([self._r * math.cos(a), self._r * math.sin(a), a + 1.0])

    def _velocity(self, context, out):
        # Moving along the circle: speed r w along the heading a + pi/2,
        # which is the body's heading a + 1 turned by pi/2 - 1.
        speed = self._r * self._w
        out.SetFromVector(
            [
                speed * math.cos(math.pi / 2 - 1.0),
                speed * math.sin(math.pi / 2 - 1.0),
                self._w,
            ]
        )


def _run(roi: bool, duration_s: float, faults=None):
    builder = DiagramBuilder()
    source = builder.AddSystem(_Circle())
    handles = add_marker_camera(
        builder,
        source.GetOutputPort("pose"),
        CameraConfig(roi=roi),
        imaging=ImagingConfig(),
        velocity_output_port=source.GetOutputPort("body_velocity"),
        initial_pose=(1.6, 0.0, 1.0),
        faults=faults,
        velocity_filter=False,
    )
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    estimator = handles.estimator
    period = estimator.period_s
    rows = []
    simulator.Initialize()
    for k in range(round(duration_s / period)):
        simulator.AdvanceTo((k + 0.5) * period)
        ec = estimator.GetMyContextFromRoot(context)
        pose = estimator.GetOutputPort("pose").Eval(ec)
        valid = estimator.GetOutputPort("valid").Eval(ec)[0]
        request = estimator.GetOutputPort("window_request").Eval(ec)
        t = k * period
        a = 0.5 * t
        truth = [1.6 * math.cos(a), 1.6 * math.sin(a), a + 1.0]
        rows.append(np.concatenate([[t, valid], pose, truth, request]))
    return np.array(rows), handles


def test_roi_and_full_frame_estimates_agree_on_the_same_poses():
    roi, handles = _run(True, 2.0)
    full, _ = _run(False, 2.0)
    assert handles.window_camera is not None
    assert np.all(roi[:, 1] > 0.5) and np.all(full[:, 1] > 0.5)
    # After the first (whole) frame, the windows are small.
    size = (roi[1:, 10] - roi[1:, 8]) * (roi[1:, 11] - roi[1:, 9])
    assert size.max() < 0.05 * 640 * 640
    # Both against the truth: the same accuracy (lab imaging, the
    # calibration's bias of about 1-2 mm dominates).
    err_roi = np.hypot(*(roi[:, 2:4] - roi[:, 5:7]).T)
    err_full = np.hypot(*(full[:, 2:4] - full[:, 5:7]).T)
    assert err_roi.max() < 3e-3 and err_full.max() < 3e-3
    # And against each other: the same pixels of the marker plane, the same
    # noise at the same sensor pixels; what differs is only the background
    # around the robot (parallax of the window camera), within the noise
    # (lab: 0.13 mm RMS from frame to frame).
    diff = np.hypot(*(roi[:, 2:4] - full[:, 2:4]).T)
    assert np.sqrt(np.mean(diff**2)) < 1e-4
    assert diff.max() < 3e-4
    heading = np.abs(roi[:, 4] - full[:, 4])
    assert heading.max() < math.radians(0.1)


def test_the_marker_is_reacquired_after_an_occlusion():
    rows, _ = _run(True, 2.0, DetectionFaults(occlusions=[[0.51, 0.91]]))
    t, valid, request = rows[:, 0], rows[:, 1] > 0.5, rows[:, 8:12]
    occluded = (t >= 0.51) & (t < 0.91)
    assert not valid[occluded].any()
    assert valid[~occluded].all()
    full = np.all(request == [0, 0, 640, 640], axis=1)
    # Each row holds the request for the next frame. More than
    # _TRACK_FRAMES (3) frames without a detection: the whole frame.
    last_seen = np.flatnonzero(t < 0.51)[-1]
    assert not full[1 : last_seen + 3].any()
    assert full[last_seen + 3 : np.flatnonzero(occluded)[-1] + 1].all()
    # The first frame after the occlusion finds the marker in the whole
    # frame; from then on the windows are small again.
    after = np.flatnonzero(t >= 0.91)
    assert valid[after].all() and not full[after].any()
