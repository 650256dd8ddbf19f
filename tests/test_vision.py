"""Marker-pose camera: marker, scene, estimator, velocity filter, camera loop."""

import math

import cv2
import numpy as np
import pytest
from pydrake.geometry import (
    Box,
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    GeometryFrame,
    GeometryInstance,
    MakeRenderEngineVtk,
    PerceptionProperties,
    RenderCameraCore,
    RenderEngineVtkParams,
    RenderLabel,
    Rgba,
    SceneGraph,
)
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink
from pydrake.systems.sensors import RgbdSensor

from systems.model.angles import wrap_angle
from vision.camera_loop import add_marker_camera
from vision.estimator import (
    DetectionFaults,
    MarkerPoseEstimator,
    detect_marker,
    fit_rigid_2d,
    ippe_pose_from_corners,
    make_detector,
)
from vision.imaging import ImagingConfig
from vision.marker import MarkerConfig, marker_image, write_marker_texture
from vision.scene import (
    CameraConfig,
    PlanarPoseToGeometryPose,
    add_marker_scene,
    backproject_to_plane,
)
from vision.velocity_filter import PoseVelocityEstimator, VelocityFilterConfig

#: Poses across the workspace: centre, mid radius, near the wall (the robot's
#: centre stays 0.35 m inside the 2.5 m wall), headings including +-pi.
TEST_POSES = np.array(
    [
        [0.0, 0.0, 0.0],
        [0.0, 0.0, math.pi - 1e-3],
        [0.0, 0.0, -math.pi + 1e-3],
        [0.013, -0.021, math.radians(45.0)],
        [0.5, 0.3, math.radians(10.0)],
        [-0.8, 1.1, math.radians(-30.0)],
        [1.2, -0.7, math.radians(100.0)],
        [-1.5, -0.4, math.radians(-135.0)],
        [0.3, 1.6, math.radians(179.0)],
        [2.1, 0.0, 0.0],
        [-2.1, 0.0, math.radians(90.0)],
        [0.0, 2.1, math.radians(-90.0)],
        [0.0, -2.1, math.radians(180.0)],
        [1.485, 1.485, math.radians(-179.5)],
        [-1.485, 1.485, math.radians(30.0)],
        [-1.485, -1.485, math.radians(-60.0)],
        [1.485, -1.485, math.radians(135.0)],
        [2.05, 0.45, math.radians(7.0)],
        [-0.45, -2.05, math.radians(-170.0)],
        [0.91, 0.17, math.radians(63.0)],
    ]
)


class _Trajectory(LeafSystem):
    """pose(t) = f(t): a ground-truth pose source for the camera."""

    def __init__(self, f):
        super().__init__()
        self._f = f
        self.DeclareVectorOutputPort(
            "pose", 3, lambda c, o: o.SetFromVector(f(c.get_time()))
        )


def _circle(t):
    return np.array([1.2 * math.cos(0.5 * t), 1.2 * math.sin(0.5 * t), 2.9 + 1.5 * t])


def _wiggle(t):
    return np.array(
        [
            0.8 * math.sin(0.6 * t) + 0.2 * math.sin(1.3 * t),
            0.6 * math.sin(0.45 * t + 0.3) - 0.5,
            2.0 * math.sin(0.5 * t) + 0.4 * t + 2.0,
        ]
    )


def _wiggle_rate(t):
    return np.array(
        [
            0.48 * math.cos(0.6 * t) + 0.26 * math.cos(1.3 * t),
            0.27 * math.cos(0.45 * t + 0.3),
            1.0 * math.cos(0.5 * t) + 0.4,
        ]
    )


@pytest.fixture(scope="module")
def static_scene():
    """Default scene and camera with a fixed-pose input (no simulation)."""
    builder = DiagramBuilder()
    scene = add_marker_scene(
        builder, wall_radius_m=2.5, obstacles=((-0.6, -1.2, 0.1), (1.0, 1.0, 0.15))
    )
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    estimator = MarkerPoseEstimator(
        scene.camera_config, scene.marker_config, scene.marker_height_m
    )
    pose_context = scene.pose_to_geometry.GetMyContextFromRoot(context)
    sensor_context = scene.sensor.GetMyContextFromRoot(context)

    def render(pose):
        scene.pose_to_geometry.get_input_port().FixValue(pose_context, np.asarray(pose))
        return scene.sensor.color_image_output_port().Eval(sensor_context).data

    return scene, estimator, render


def _simulate(pose_fn, duration, **camera_kwargs):
    builder = DiagramBuilder()
    source = builder.AddSystem(_Trajectory(pose_fn))
    handles = add_marker_camera(
        builder, source.get_output_port(), initial_pose=pose_fn(0.0), **camera_kwargs
    )
    logs = {}
    for name, size in (("pose", 3), ("valid", 1), ("timestamp", 1)):
        logs[name] = builder.AddSystem(VectorLogSink(size))
        builder.Connect(
            handles.estimator.GetOutputPort(name), logs[name].get_input_port()
        )
    if handles.velocity_filter is not None:
        for name in ("pose", "body_velocity"):
            logs["filter_" + name] = builder.AddSystem(VectorLogSink(3))
            builder.Connect(
                handles.velocity_filter.GetOutputPort(name),
                logs["filter_" + name].get_input_port(),
            )
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    data = {name: log.FindLog(context).data().T for name, log in logs.items()}
    data["time"] = logs["pose"].FindLog(context).sample_times()
    counts = handles.estimator.frame_counts(
        handles.estimator.GetMyContextFromRoot(context)
    )
    return handles, data, counts


def _samples(data):
    """One row per released camera sample (the logs repeat between frames)."""
    stamps = data["timestamp"][:, 0]
    _, first = np.unique(stamps, return_index=True)
    rows = np.array([k for k in sorted(first) if np.isfinite(stamps[k])])
    return {name: value[rows] for name, value in data.items()}


# ---------------------------------------------------------------------------
# Marker and configuration.
# ---------------------------------------------------------------------------


def test_marker_image_has_quiet_zone_and_upright_corners(tmp_path):
    config = MarkerConfig(dictionary="DICT_4X4_50", marker_id=7, cell_px=10)
    image = marker_image(config)
    n = (config.cells + 2 * config.quiet_zone_cells) * config.cell_px
    assert image.shape == (n, n)
    border = config.quiet_zone_cells * config.cell_px
    assert image[:border].min() == 255 and image[:, -border:].min() == 255
    corners = detect_marker(make_detector(config), image, 7)
    # TL, TR, BR, BL of the black square, in image order (upright).
    expected = (
        np.array(
            [
                [border, border],
                [n - border, border],
                [n - border, n - border],
                [border, n - border],
            ]
        )
        - 0.5
    )
    np.testing.assert_allclose(corners, expected, atol=1.0)
    path = write_marker_texture(config, tmp_path)
    assert path.exists() and write_marker_texture(config, tmp_path) == path
    np.testing.assert_array_equal(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), image)
    s = 0.5 * config.side_m
    np.testing.assert_allclose(config.corners_body()[0], [s, s])  # TL: front left


@pytest.mark.parametrize(
    "factory, match",
    [
        (lambda: CameraConfig(width=0), "CameraConfig.width"),
        (lambda: CameraConfig(height=10.5), "CameraConfig.height"),
        (lambda: CameraConfig(fov_y_deg=180.0), "CameraConfig.fov_y_deg"),
        (lambda: CameraConfig(height_m=-1.0), "CameraConfig.height_m"),
        (lambda: CameraConfig(frame_rate_hz=0.0), "CameraConfig.frame_rate_hz"),
        (lambda: CameraConfig(x_m=math.nan), "CameraConfig.x_m"),
        (lambda: CameraConfig(far_m=2.0), "CameraConfig.far_m"),
        (
            lambda: CameraConfig(render_offset_px=(0.0,)),
            "CameraConfig.render_offset_px",
        ),
        (lambda: MarkerConfig(dictionary="DICT_5X5_7"), "MarkerConfig.dictionary"),
        (lambda: MarkerConfig(marker_id=50), "MarkerConfig.marker_id"),
        (lambda: MarkerConfig(side_m=0.0), "MarkerConfig.side_m"),
        (lambda: MarkerConfig(quiet_zone_cells=0), "MarkerConfig.quiet_zone_cells"),
        (lambda: MarkerConfig(cell_px=2.5), "MarkerConfig.cell_px"),
        (
            lambda: DetectionFaults(drop_probability=1.5),
            "DetectionFaults.drop_probability",
        ),
        (
            lambda: DetectionFaults(occlusions=((1.0, 0.5),)),
            "DetectionFaults.occlusions",
        ),
        (lambda: VelocityFilterConfig(period_s=0.0), "VelocityFilterConfig.period_s"),
        (lambda: MarkerPoseEstimator(latency_s=-0.1), "MarkerPoseEstimator.latency_s"),
        (lambda: MarkerPoseEstimator(period_s=0.0), "MarkerPoseEstimator.period_s"),
        (
            lambda: MarkerPoseEstimator(initial_pose=(0, 0)),
            "MarkerPoseEstimator.initial_pose",
        ),
    ],
)
def test_bad_config_is_a_clear_error(factory, match):
    with pytest.raises(ValueError, match=match):
        factory()


def test_marker_too_large_for_top_plate():
    with pytest.raises(ValueError, match="does not fit"):
        add_marker_scene(DiagramBuilder(), marker_config=MarkerConfig(side_m=0.35))


def test_default_camera_sees_the_whole_workspace():
    camera = CameraConfig()
    # Floor, marker plane and a 0.5 m wall top: the 2.5 m disc with margin.
    for z in (0.0, 0.152, 0.5):
        assert camera.sees_disc(2.5 + 0.1, z_m=z)
    footprint = camera.footprint(0.0)
    assert np.all(np.abs(footprint) > 2.9)
    # The NOTES' 60 degree camera 2.5 m up does not.
    assert not CameraConfig(
        width=640, height=480, fov_y_deg=60.0, height_m=2.5
    ).sees_disc(2.5)
    # Image top-left is world (-x, +y): u along +x, v along -y.
    assert footprint[0, 0] < 0 < footprint[0, 1]


def test_render_offset_matches_rasterized_edges():
    """RenderEngineVtk draws half a pixel up-left of CameraInfo's principal
    point; CameraConfig.render_offset_px corrects it. A black square on a
    white floor: a pixel is black iff its centre (OpenCV convention) is
    inside the square, so the first black column is ceil(u_left)."""
    camera = CameraConfig()
    builder = DiagramBuilder()
    sg = builder.AddSystem(SceneGraph())
    sg.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    source = sg.RegisterSource("edges")
    frame = sg.RegisterFrame(source, GeometryFrame("square"))

    def perception(rgba):
        props = PerceptionProperties()
        props.AddProperty("label", "id", RenderLabel(1))
        props.AddProperty("phong", "diffuse", rgba)
        return props

    floor = sg.RegisterAnchoredGeometry(
        source,
        GeometryInstance(RigidTransform([0, 0, -0.01]), Box(20, 20, 0.02), "floor"),
    )
    sg.AssignRole(source, floor, perception(Rgba(1, 1, 1, 1)))
    square = sg.RegisterGeometry(
        source,
        frame,
        GeometryInstance(
            RigidTransform([0, 0, 0.0005]), Box(0.5, 0.5, 0.001), "square"
        ),
    )
    sg.AssignRole(source, square, perception(Rgba(0, 0, 0, 1)))
    to_pose = builder.AddSystem(PlanarPoseToGeometryPose(source, frame))
    builder.Connect(to_pose.get_output_port(), sg.get_source_pose_port(source))
    core = RenderCameraCore(
        "vtk", camera.camera_info(), ClippingRange(0.1, 20), RigidTransform()
    )
    sensor = builder.AddSystem(
        RgbdSensor(
            sg.world_frame_id(),
            camera.X_WC(),
            ColorRenderCamera(core, False),
            DepthRenderCamera(core, DepthRange(0.1, 20)),
        )
    )
    builder.Connect(sg.get_query_output_port(), sensor.query_object_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    K = camera.intrinsic_matrix()
    depth = camera.height_m - 0.001
    for frac in (0.1, 0.3, 0.7, 0.9):
        u_left, v_top = 350 + frac, 250 + frac  # OpenCV convention
        x_left = (u_left - K[0, 2]) * depth / K[0, 0]
        y_top = -(v_top - K[1, 2]) * depth / K[1, 1]
        to_pose.get_input_port().FixValue(
            to_pose.GetMyContextFromRoot(context), [x_left + 0.25, y_top - 0.25, 0.0]
        )
        image = (
            sensor.color_image_output_port()
            .Eval(sensor.GetMyContextFromRoot(context))
            .data[:, :, 0]
        )
        row, col = int(v_top) + 10, int(u_left) + 10
        assert np.argmax(image[row] < 128) == math.ceil(u_left)
        assert np.argmax(image[:, col] < 128) == math.ceil(v_top)


# ---------------------------------------------------------------------------
# Pose accuracy from rendered images.
# ---------------------------------------------------------------------------


def test_pose_accuracy_across_the_workspace(static_scene):
    scene, estimator, render = static_scene
    K, X_WC = estimator.model.K, scene.camera_config.X_WC()
    planar, ippe, times = [], [], []
    ippe_failures = 0
    for pose in TEST_POSES:
        rgba = render(pose)
        estimate, _, detect_s, estimate_s = estimator.measure(rgba)
        assert estimate is not None, f"marker not found at {pose}"
        error = estimate - pose
        error[2] = wrap_angle(error[2])
        planar.append(error)
        gray = cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY)
        corners = detect_marker(
            estimator._detector, gray, scene.marker_config.marker_id
        )
        cross, tilt = ippe_pose_from_corners(corners, K, X_WC, scene.marker_config)
        if cross is None:  # IPPE degenerates (NaN) for some centred views
            ippe_failures += 1
        else:
            error = cross - pose
            error[2] = wrap_angle(error[2])
            ippe.append(error)
        times.append(detect_s + estimate_s)
    planar, ippe = np.array(planar), np.array(ippe)
    position = np.hypot(planar[:, 0], planar[:, 1])
    heading = np.degrees(np.abs(planar[:, 2]))
    ippe_position = np.hypot(ippe[:, 0], ippe[:, 1])
    rms = lambda v: float(np.sqrt(np.mean(v**2)))  # noqa: E731
    print(
        f"\nplanar fit over {len(TEST_POSES)} poses: position rms {1e3 * rms(position):.3f} "
        f"max {1e3 * position.max():.3f} mm, heading rms {rms(heading):.3f} "
        f"max {heading.max():.3f} deg"
    )
    print(
        f"IPPE cross-check: position rms {1e3 * rms(ippe_position):.1f} max "
        f"{1e3 * ippe_position.max():.1f} mm, heading rms "
        f"{rms(np.degrees(ippe[:, 2])):.3f} max {np.degrees(np.abs(ippe[:, 2])).max():.3f} deg"
        f" ({ippe_failures} of {len(TEST_POSES)} failed)"
    )
    print(f"detect + estimate (full frame): median {1e3 * np.median(times):.2f} ms")
    # The camera's accuracy targets (3 mm / 10 mm position rms / max, 0.5 /
    # 2 degrees heading), and a regression bound well inside them.
    assert rms(position) <= 0.003 and position.max() <= 0.010
    assert rms(heading) <= 0.5 and heading.max() <= 2.0
    assert rms(position) <= 0.0005 and rms(heading) <= 0.25
    # The planar fit is far more accurate than the unconstrained PnP.
    assert rms(position) < 0.1 * rms(ippe_position)


def test_no_heading_outlier_where_subpix_misplaces_a_corner(static_scene):
    # Around the lab run's goal, cornerSubPix puts one corner 1.4 to 2.4 px
    # off in about 2 % of the frames (a 1.5 to 2 degree heading error if
    # used). Every frame must either be found with the edge-fitted accuracy
    # or not be reported at all.
    scene, estimator, render = static_scene
    rng = np.random.default_rng(7)
    errors, missed = [], 0
    for _ in range(250):
        pose = np.array([-0.4998, -0.7998, 0.0]) + rng.uniform(-1, 1, 3) * [
            3e-4,
            3e-4,
            2e-3,
        ]
        estimate, *_ = estimator.measure(render(pose))
        if estimate is None:
            missed += 1
            continue
        errors.append(abs(wrap_angle(estimate[2] - pose[2])))
    assert missed <= 2
    assert math.degrees(max(errors)) < 0.5


def test_turned_and_shifted_camera_agrees_with_the_estimator():
    camera = CameraConfig(
        width=800,
        height=600,
        fov_y_deg=60.0,
        height_m=3.0,
        x_m=0.3,
        y_m=-0.2,
        yaw_deg=30.0,
    )
    marker = MarkerConfig(marker_id=3, side_m=0.16)
    builder = DiagramBuilder()
    scene = add_marker_scene(builder, camera, marker)
    context = builder.Build().CreateDefaultContext()
    estimator = MarkerPoseEstimator(camera, marker)
    for pose in ([0.0, 0.0, 0.0], [0.9, -0.5, 2.5], [-1.0, 0.6, -1.2]):
        scene.pose_to_geometry.get_input_port().FixValue(
            scene.pose_to_geometry.GetMyContextFromRoot(context), pose
        )
        rgba = (
            scene.sensor.color_image_output_port()
            .Eval(scene.sensor.GetMyContextFromRoot(context))
            .data
        )
        estimate, *_ = estimator.measure(rgba)
        assert np.hypot(*(estimate[:2] - pose[:2])) < 0.001
        assert abs(wrap_angle(estimate[2] - pose[2])) < math.radians(0.3)


def test_planar_fit_is_exact_on_exact_corners():
    marker = MarkerConfig()
    camera = CameraConfig(x_m=0.3, y_m=-0.2, yaw_deg=20.0)
    estimator = MarkerPoseEstimator(camera, marker, 0.152)
    for pose in TEST_POSES[::3]:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        world = marker.corners_body() @ np.array([[c, s], [-s, c]]) + pose[:2]
        pixels = estimator.model.project(world)
        np.testing.assert_allclose(
            backproject_to_plane(pixels, estimator.model.K, camera.X_WC(), 0.152),
            world,
            atol=1e-12,
        )
        estimate, residual = estimator.model.pose(pixels)
        np.testing.assert_allclose(estimate[:2], pose[:2], atol=1e-12)
        assert abs(wrap_angle(estimate[2] - pose[2])) < 1e-12 and residual < 1e-12
    theta, t, rms = fit_rigid_2d(
        np.eye(2), np.array([[0.0, 1.0], [-1.0, 0.0]]) + [1.0, 2.0]
    )
    assert theta == pytest.approx(math.pi / 2) and rms < 1e-15
    np.testing.assert_allclose(t, [1.0, 2.0], atol=1e-15)


# ---------------------------------------------------------------------------
# The estimator in a simulation: timing, latency, occlusion, frame drops.
# ---------------------------------------------------------------------------


def test_estimator_in_the_loop_latency_and_occlusion():
    latency = 0.05  # 1.5 frames at 30 Hz
    handles, data, counts = _simulate(
        _circle,
        1.0,
        latency_s=latency,
        faults=DetectionFaults(occlusions=((0.4, 0.55),)),
        velocity_filter=False,
    )
    samples = _samples(data)
    stamps = samples["timestamp"][:, 0]
    period = handles.estimator.period_s
    np.testing.assert_allclose(stamps, period * np.arange(len(stamps)), atol=1e-9)
    # The sample logged at time t was released at t - latency - (less than a period).
    released = samples["time"]
    assert np.all(released - stamps >= latency - 1e-9)
    assert np.all(released - stamps <= latency + period + 1e-9)
    valid = samples["valid"][:, 0] > 0.5
    occluded = (stamps >= 0.4) & (stamps < 0.55)
    np.testing.assert_array_equal(valid, ~occluded)
    truth = np.array([_circle(t) for t in stamps])
    error = samples["pose"] - truth
    assert np.max(np.hypot(error[valid, 0], error[valid, 1])) < 0.002
    assert np.max(np.abs(error[valid, 2])) < math.radians(0.5)
    # Held pose while occluded: the last valid one.
    last_valid = np.flatnonzero(valid & (stamps < 0.4))[-1]
    for k in np.flatnonzero(occluded):
        np.testing.assert_array_equal(samples["pose"][k], samples["pose"][last_valid])
    # The heading is unwrapped: it follows 2.9 + 1.5 t continuously through pi
    # (the error above is not wrapped).
    assert samples["pose"][-1, 2] > math.pi + 1.0
    assert counts["frames"] == 30 and counts["lost"] == int(occluded.sum())
    assert counts["detected"] == 30 - counts["lost"]
    # Every frame processed (the occluded ones are not) is timed: render,
    # detect, estimate. The figures themselves are the host's, `mecanum-ftc
    # bench` reports them.
    processed = 30 - int(occluded.sum())
    times = handles.estimator.frame_times_s()
    assert times.shape == (processed, 3) and np.all(times >= 0.0)
    summary = handles.estimator.timing_summary()
    print(f"\ntime per frame (render + detect + estimate): {summary}")
    assert summary["frames"] == processed - 1  # the first (VTK's set-up) left out


def test_velocity_filter_predicts_over_the_camera_latency():
    # A straight line at constant velocity (0.3, -0.2) m/s and 0.4 rad/s:
    # the estimator reports poses `latency` old, i.e. |v| latency = 36 mm
    # behind; the filter (lead_s = latency) predicts them back to the present.
    def line(t):
        return np.array([-0.6 + 0.3 * t, 0.4 - 0.2 * t, 0.3 + 0.4 * t])

    latency = 0.1
    handles, data, _ = _simulate(line, 2.0, latency_s=latency)
    assert handles.velocity_filter.config.lead_s == latency
    settled = data["time"] >= 1.0
    truth = np.array([line(t) for t in data["time"][settled]])
    lag = np.hypot(*(data["pose"][settled, :2] - truth[:, :2]).T)
    filtered = np.hypot(*(data["filter_pose"][settled, :2] - truth[:, :2]).T)
    speed, period = math.hypot(0.3, 0.2), handles.estimator.period_s
    # The prediction removes the latency's share of the lag ...
    assert np.mean(lag) - np.mean(filtered) > 0.9 * speed * latency
    # ... what is left is the hold between frames: a VectorLogSink samples
    # just before each update, one period after the value it shows.
    assert np.mean(filtered) < speed * period + 0.001


def test_latency_of_whole_frames_uses_one_event():
    handles, data, _ = _simulate(
        _circle, 0.3, latency_s=2.0 / 30.0, velocity_filter=False
    )
    samples = _samples(data)
    assert not handles.estimator._separate_release
    # Released at stamp + 2 periods, logged (before the next update) a period later.
    np.testing.assert_allclose(
        samples["time"] - samples["timestamp"][:, 0], 3.0 / 30.0, atol=1e-9
    )


def test_frame_drops_are_seeded_and_deterministic():
    faults = DetectionFaults(drop_probability=0.3, seed=11)
    pattern = [faults.frame_lost(k, k / 30.0) for k in range(2000)]
    assert pattern == [faults.frame_lost(k, k / 30.0) for k in range(2000)]
    assert 0.25 < np.mean(pattern) < 0.35
    other = DetectionFaults(drop_probability=0.3, seed=12)
    assert pattern != [other.frame_lost(k, k / 30.0) for k in range(2000)]
    _, data, counts = _simulate(
        lambda t: np.array([0.2, -0.1, 0.3]), 1.0, faults=faults, velocity_filter=False
    )
    samples = _samples(data)
    np.testing.assert_array_equal(
        samples["valid"][:, 0] < 0.5, pattern[: len(samples["valid"])]
    )
    assert counts["lost"] == sum(pattern[:30])


# ---------------------------------------------------------------------------
# Velocity filter.
# ---------------------------------------------------------------------------


def _run_filter(config, stamps, poses, valid):
    f = PoseVelocityEstimator(config)
    context = f.CreateDefaultContext()
    outputs = []
    for stamp, pose, ok in zip(stamps, poses, valid):
        f.GetInputPort("pose").FixValue(context, pose)
        f.GetInputPort("valid").FixValue(context, [float(ok)])
        f.GetInputPort("timestamp").FixValue(context, [stamp])
        outputs.append(
            np.concatenate(
                [
                    f.GetOutputPort("pose").Eval(context),
                    f.GetOutputPort("body_velocity").Eval(context),
                    f.GetOutputPort("valid").Eval(context),
                ]
            )
        )
        # Commit as the periodic update would.
        state = context.get_discrete_state(0).get_value()
        context.SetDiscreteState(0, f._step(state, pose, bool(ok), stamp))
    return np.array(outputs)


def test_velocity_filter_constant_velocity_wrapped_heading_and_dropouts():
    period = 1.0 / 30.0
    stamps = period * np.arange(120)
    velocity = np.array([0.3, -0.2, 2.0])
    truth = np.array([0.1, 0.2, 3.0]) + stamps[:, None] * velocity
    measured = truth.copy()
    measured[:, 2] = wrap_angle(measured[:, 2])  # jumps by 2 pi at +-pi
    valid = np.ones(len(stamps), bool)
    valid[60:75] = False  # a 0.5 s dropout
    out = _run_filter(VelocityFilterConfig(period_s=period), stamps, measured, valid)
    assert out[0, 6] == 1.0
    # Heading continuous (unwrapped) and converged.
    assert np.max(np.abs(np.diff(out[:, 2]))) < 0.1
    np.testing.assert_allclose(out[-1, :3], truth[-1], atol=1e-4)
    c, s = math.cos(truth[-1, 2]), math.sin(truth[-1, 2])
    body = [
        c * velocity[0] + s * velocity[1],
        -s * velocity[0] + c * velocity[1],
        velocity[2],
    ]
    np.testing.assert_allclose(out[-1, 3:6], body, atol=1e-3)
    # During the dropout the output is predicted forward with the velocity.
    np.testing.assert_allclose(out[74, :2], truth[74, :2], atol=2e-3)


def test_velocity_filter_on_camera_poses():
    _, data, counts = _simulate(_wiggle, 6.0)
    assert counts["detection_rate"] == 1.0
    samples = _samples(data)
    stamps = samples["timestamp"][:, 0]
    truth = np.array([_wiggle(t) for t in stamps])
    rates = np.array([_wiggle_rate(t) for t in stamps])
    c, s = np.cos(truth[:, 2]), np.sin(truth[:, 2])
    body = np.column_stack(
        [
            c * rates[:, 0] + s * rates[:, 1],
            -s * rates[:, 0] + c * rates[:, 1],
            rates[:, 2],
        ]
    )
    settle = stamps > 0.5
    velocity_error = (samples["filter_body_velocity"] - body)[settle]
    pose_error = (samples["filter_pose"] - truth)[settle]
    rms = np.sqrt(np.mean(velocity_error**2, axis=0))
    worst = np.abs(velocity_error).max(axis=0)
    print(
        f"\nvelocity filter: ux, uy rms {1e3 * rms[0]:.1f}, {1e3 * rms[1]:.1f} mm/s "
        f"(max {1e3 * worst[0]:.1f}, {1e3 * worst[1]:.1f}), w rms {rms[2]:.4f} rad/s "
        f"(max {worst[2]:.4f}); pose rms "
        f"{1e3 * np.sqrt(np.mean(pose_error[:, :2] ** 2)):.3f} mm, "
        f"{np.degrees(np.sqrt(np.mean(pose_error[:, 2] ** 2))):.3f} deg"
    )
    assert rms[0] < 0.012 and rms[1] < 0.012 and rms[2] < 0.05
    assert worst[0] < 0.05 and worst[1] < 0.05 and worst[2] < 0.2
    # The heading passes +-pi (2 + 0.4 t + 2 sin(0.5 t)) without a jump.
    assert np.max(np.abs(np.diff(samples["filter_pose"][:, 2]))) < 0.2


# ---------------------------------------------------------------------------
# Camera after the slip plant.
# ---------------------------------------------------------------------------


def test_camera_after_the_slip_plant():
    from diagrams.simulation import make_simulator
    from systems.plant.slip_plant import MecanumSlipPlant

    builder = DiagramBuilder()
    plant = builder.AddSystem(MecanumSlipPlant())
    torques = builder.AddSystem(ConstantVectorSource([0.4, 0.4, 0.4, 0.4]))
    builder.Connect(torques.get_output_port(), plant.GetInputPort("applied_torque"))
    # The ideal frames: this checks the plumbing to 2 mm (the lab imaging's
    # accuracy is tests/test_imaging.py's).
    handles = add_marker_camera(
        builder, plant.GetOutputPort("pose"), imaging=ImagingConfig.ideal()
    )
    truth_log = builder.AddSystem(VectorLogSink(3))
    builder.Connect(plant.GetOutputPort("pose"), truth_log.get_input_port())
    logs = {}
    for name, size in (("pose", 3), ("timestamp", 1), ("valid", 1)):
        logs[name] = builder.AddSystem(VectorLogSink(size))
        builder.Connect(
            handles.estimator.GetOutputPort(name), logs[name].get_input_port()
        )
    diagram = builder.Build()
    simulator = make_simulator(diagram)
    simulator.AdvanceTo(1.0)
    context = simulator.get_context()
    truth = truth_log.FindLog(context)
    moved = np.linalg.norm(truth.data()[:2, -1] - truth.data()[:2, 0])
    assert moved > 0.05
    estimate = logs["pose"].FindLog(context).data().T
    stamps = logs["timestamp"].FindLog(context).data()[0]
    valid = logs["valid"].FindLog(context).data()[0] > 0.5
    assert valid[-1]
    keep = valid & np.isfinite(stamps)
    truth_at = np.column_stack(
        [
            np.interp(stamps[keep], truth.sample_times(), truth.data()[i])
            for i in range(3)
        ]
    )
    error = estimate[keep] - truth_at
    assert np.max(np.hypot(error[:, 0], error[:, 1])) < 0.002
    assert np.max(np.abs(wrap_angle(error[:, 2]))) < math.radians(0.5)
