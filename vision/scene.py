"""The rendered scene: floor, robot body with its marker, and the ceiling camera.

:func:`add_marker_scene` adds to a ``DiagramBuilder`` a ``SceneGraph`` with a
VTK renderer, the floor, the robot body carrying the textured marker (a free
frame whose pose comes from a planar pose input, see
:class:`PlanarPoseToGeometryPose`) and an ``RgbdSensor`` looking straight down.

Camera convention: the camera body sits at (x_m, y_m, height_m) and looks
down the world -z axis; with ``yaw_deg = 0`` its image x axis (columns, u) is
the world +x axis and its image y axis (rows, v) is the world -y axis, so the
top of the image is world +y. In Drake's camera frame C (X right, Y down,
Z along the optical axis) that is ``R_WC = RotX(pi)`` (then ``RotZ(yaw)`` in
the world).

Pixel convention: :meth:`CameraConfig.intrinsic_matrix` is in OpenCV's
convention (integer coordinates are pixel centres) and matches what
``RenderEngineVtk`` draws. Drake 1.51.1's ``CameraInfo(width, height, fov_y)``
puts the principal point at (w/2 - 0.5, h/2 - 0.5), but the VTK renderer
draws the image half a pixel up and left of that (measured with straight
polygon edges, see ``tests/test_vision.py``): ``render_offset_px``
(-0.5, -0.5) corrects it. Without it every pose comes out biased by half a
pixel, about 4.5 mm with the default camera.
"""

# No `from __future__ import annotations`: CameraConfig is loaded from YAML
# (pydrake.common.yaml needs the field types at run time).
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Box,
    ClippingRange,
    ColorRenderCamera,
    Cylinder,
    DepthRange,
    DepthRenderCamera,
    FramePoseVector,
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
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from systems.model.parameters import BODY_CENTER_HEIGHT_M, BODY_SIZE_M
from systems.model.validation import check
from vision.marker import MarkerConfig, write_marker_texture

FLOOR_RGBA = Rgba(0.5, 0.5, 0.5, 1.0)
BODY_RGBA = Rgba(0.15, 0.15, 0.2, 1.0)
WALL_RGBA = Rgba(0.75, 0.7, 0.6, 1.0)
OBSTACLE_RGBA = Rgba(0.8, 0.35, 0.2, 1.0)


def marker_plane_height_m(marker_config: MarkerConfig) -> float:
    """Height of the marker's top surface above the floor [m] (0.152 m by
    default): the body's top plate plus the marker plate."""
    return BODY_CENTER_HEIGHT_M + 0.5 * BODY_SIZE_M[2] + marker_config.thickness_m


@dataclass
class CameraConfig:
    """The ceiling camera: intrinsics, mounting and frame rate.

    - ``width``, ``height`` [px], ``fov_y_deg``: a pinhole camera with square
      pixels and a centred principal point (Drake's ``CameraInfo``).
    - ``x_m``, ``y_m``, ``height_m``: camera position, ``height_m`` above the
      floor; ``yaw_deg`` turns it about the vertical (0: image up = world +y).
    - ``frame_rate_hz``: the estimator samples the (continuous-output)
      ``RgbdSensor`` at this rate.
    - ``near_m``, ``far_m``: clipping range.
    - ``render_offset_px``: (du, dv) added to CameraInfo's principal point to
      get the one the VTK renderer actually uses (see the module doc).

    The default, 640 x 640 px with a 74 degree vertical (and horizontal)
    field of view 4 m above the floor, sees +-3.0 m of the floor and a disc
    of radius 2.64 m still at 0.5 m above the floor (a wall top): the whole
    2.5 m workspace with margin. The image is square because the workspace
    is a disc. It images the marker plane at about 110 px/m: the 0.28 m
    marker spans about 31 px, a marker cell 5.2 px, enough for detection
    under the ``lab`` imaging (:mod:`vision.imaging`) and, with the
    edge-line corner refinement of the estimator, for about 0.1 mm and 0.1
    degree RMS on ideal frames. The size is set by the render cost:
    RenderEngineVtk renders in software here, at about 45 ns per pixel
    (640 x 640: about 16-19 ms; 1280 x 1024: about 55 ms a frame, for
    0.07 mm and 0.05 degree RMS).
    """

    width: int = 640
    height: int = 640
    fov_y_deg: float = 74.0
    height_m: float = 4.0
    x_m: float = 0.0
    y_m: float = 0.0
    #: Camera yaw about the vertical (0: image up = world +y).
    yaw_deg: float = 0.0
    frame_rate_hz: float = 30.0
    near_m: float = 0.1
    far_m: float = 20.0
    render_offset_px: list[float] = field(default_factory=lambda: [-0.5, -0.5])
    #: Name of the VTK render engine in the scene graph.
    renderer_name: str = "vtk"
    #: Render only the window around the predicted marker (the whole frame
    #: to (re)acquire it), see :mod:`vision.roi_camera`; False: every frame
    #: whole (the ``RgbdSensor``).
    roi: bool = True

    def __post_init__(self):
        self.validate()

    def validate(self) -> "CameraConfig":
        def require(name, allowed, predicate=lambda v: True):
            check(f"CameraConfig.{name}", getattr(self, name), allowed, predicate)

        for name in ("width", "height"):
            require(
                name,
                "an integer in [16, 8192] px",
                lambda v: isinstance(v, (int, np.integer)) and 16 <= v <= 8192,
            )
        require("fov_y_deg", "in [1, 150] degrees", lambda v: 1.0 <= v <= 150.0)
        require(
            "height_m", "in [0.5, 50] m above the floor", lambda v: 0.5 <= v <= 50.0
        )
        for name in ("x_m", "y_m", "yaw_deg"):
            require(name, "finite")
        require("frame_rate_hz", "in [0.1, 1000] Hz", lambda v: 0.1 <= v <= 1000.0)
        require(
            "near_m",
            f"in (0, height_m - 0.5) = (0, {self.height_m - 0.5:g}) m",
            lambda v: 0.0 < v < self.height_m - 0.5,
        )
        require(
            "far_m", f"> height_m = {self.height_m:g} m", lambda v: v > self.height_m
        )
        offset = self.render_offset_px
        if len(offset) != 2:
            raise ValueError(
                f"CameraConfig.render_offset_px = {offset!r} is invalid: "
                "must be two values (du, dv)"
            )
        for v in offset:
            check(
                "CameraConfig.render_offset_px",
                v,
                "within +-2 px",
                lambda v: abs(v) <= 2.0,
            )
        if not isinstance(self.roi, bool):
            raise ValueError(
                f"CameraConfig.roi = {self.roi!r} is invalid: must be true or false"
            )
        if not (isinstance(self.renderer_name, str) and self.renderer_name):
            raise ValueError(
                f"CameraConfig.renderer_name = {self.renderer_name!r} is "
                "invalid: must be a non-empty string"
            )
        return self

    @property
    def period_s(self) -> float:
        return 1.0 / self.frame_rate_hz

    def camera_info(self) -> CameraInfo:
        """Drake's intrinsics (principal point at (w/2 - 0.5, h/2 - 0.5))."""
        return CameraInfo(self.width, self.height, math.radians(self.fov_y_deg))

    def intrinsic_matrix(self) -> np.ndarray:
        """3x3 K in OpenCV's convention, matching the rendered images."""
        info = self.camera_info()
        return np.array(
            [
                [info.focal_x(), 0.0, info.center_x() + self.render_offset_px[0]],
                [0.0, info.focal_y(), info.center_y() + self.render_offset_px[1]],
                [0.0, 0.0, 1.0],
            ]
        )

    def X_WC(self) -> RigidTransform:
        """Pose of the camera (Drake camera frame: X right, Y down, Z forward)."""
        R = RotationMatrix.MakeZRotation(
            math.radians(self.yaw_deg)
        ) @ RotationMatrix.MakeXRotation(math.pi)
        return RigidTransform(R, [self.x_m, self.y_m, self.height_m])

    def footprint(self, z_m: float = 0.0) -> np.ndarray:
        """(4, 2) world x, y of the image corners (outer pixel edges) on the
        plane at height ``z_m``, in the order top-left, top-right,
        bottom-right, bottom-left of the image."""
        K = self.intrinsic_matrix()
        w, h = self.width, self.height
        pixels = np.array(
            [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]]
        )
        return backproject_to_plane(pixels, K, self.X_WC(), z_m)

    def sees_disc(
        self,
        radius_m: float,
        z_m: float = 0.0,
        center_xy: tuple[float, float] = (0.0, 0.0),
    ) -> bool:
        """Whether the disc (centre, radius) on the plane at ``z_m`` lies in the image."""
        return disc_margin(self.footprint(z_m), center_xy, radius_m) >= 0.0


def disc_margin(polygon: np.ndarray, center_xy, radius_m: float) -> float:
    """Smallest distance [m] by which a disc stays inside a convex polygon
    (negative if it sticks out)."""
    c = np.asarray(center_xy, dtype=float)
    margins = []
    n = len(polygon)
    # Orientation of the polygon, so that "inside" is on the same side of every edge.
    area = 0.5 * sum(
        polygon[i, 0] * polygon[(i + 1) % n, 1]
        - polygon[(i + 1) % n, 0] * polygon[i, 1]
        for i in range(n)
    )
    sign = 1.0 if area > 0 else -1.0
    for i in range(n):
        a, b = polygon[i], polygon[(i + 1) % n]
        edge = b - a
        normal_in = sign * np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
        margins.append(float(normal_in @ (c - a)) - radius_m)
    return min(margins)


def backproject_to_plane(
    pixels: np.ndarray, K: np.ndarray, X_WC: RigidTransform, z_m: float
) -> np.ndarray:
    """World (x, y) where the rays through ``pixels`` (N, 2) meet the plane z = z_m."""
    return backproject_rays(
        pixels, K, X_WC.rotation().matrix(), X_WC.translation(), z_m
    )


def backproject_rays(
    pixels: np.ndarray, K: np.ndarray, R: np.ndarray, p: np.ndarray, z_m: float
) -> np.ndarray:
    """:func:`backproject_to_plane` with the camera pose X_WC given as its
    rotation matrix ``R`` and translation ``p`` (read once by a caller that
    back-projects every frame)."""
    pixels = np.asarray(pixels, dtype=float)
    rays_C = np.empty((len(pixels), 3))
    rays_C[:, 0] = (pixels[:, 0] - K[0, 2]) / K[0, 0]
    rays_C[:, 1] = (pixels[:, 1] - K[1, 2]) / K[1, 1]
    rays_C[:, 2] = 1.0
    rays_W = rays_C @ R.T
    s = (z_m - p[2]) / rays_W[:, 2]
    return p[:2] + s[:, None] * rays_W[:, :2]


class PlanarPoseToGeometryPose(LeafSystem):
    """Planar pose (x, y, theta) -> ``FramePoseVector`` for SceneGraph.

    .. pydrake_system::

        name: PlanarPoseToGeometryPose
        input_ports:
        - pose
        output_ports:
        - geometry_pose

    ``pose`` (3): x [m], y [m], theta [rad] of the robot body frame (the
    plant's ``pose`` output). ``geometry_pose``: the pose of ``frame_id``,
    X_WB = (RotZ(theta), (x, y, z_m)), for SceneGraph's source pose port.
    """

    def __init__(self, source_id, frame_id, z_m: float = 0.0):
        super().__init__()
        self._source_id = source_id
        self._frame_id = frame_id
        self._z = float(z_m)
        self._pose_port = self.DeclareVectorInputPort("pose", 3)
        self.DeclareAbstractOutputPort(
            "geometry_pose",
            lambda: AbstractValue.Make(FramePoseVector()),
            self._calc,
            prerequisites_of_calc={self._pose_port.ticket()},
        )

    @property
    def source_id(self):
        return self._source_id

    @property
    def frame_id(self):
        return self._frame_id

    def _calc(self, context, output):
        x, y, theta = self._pose_port.Eval(context)
        output.get_mutable_value().set_value(
            self._frame_id,
            RigidTransform(RotationMatrix.MakeZRotation(theta), [x, y, self._z]),
        )


@dataclass
class MarkerScene:
    """What :func:`add_marker_scene` added (systems and geometry handles)."""

    scene_graph: SceneGraph
    source_id: object
    frame_id: object
    pose_to_geometry: PlanarPoseToGeometryPose
    sensor: RgbdSensor
    camera_config: CameraConfig
    marker_config: MarkerConfig
    marker_height_m: float
    texture_path: str
    geometry_ids: dict = field(default_factory=dict)


def _perception(
    rgba: Rgba, label: int, diffuse_map: str | None = None
) -> PerceptionProperties:
    props = PerceptionProperties()
    props.AddProperty("label", "id", RenderLabel(label))
    props.AddProperty("phong", "diffuse", rgba)
    if diffuse_map is not None:
        props.AddProperty("phong", "diffuse_map", diffuse_map)
    return props


def add_marker_scene(
    builder: DiagramBuilder,
    camera_config: CameraConfig | None = None,
    marker_config: MarkerConfig | None = None,
    *,
    scene_graph: SceneGraph | None = None,
    floor_size_m: float = 12.0,
    wall_radius_m: float | None = None,
    wall_height_m: float = 0.3,
    obstacles=(),
    obstacle_height_m: float = 0.4,
) -> MarkerScene:
    """Add the rendered scene and the ceiling camera to ``builder``.

    Registers (perception role only) the floor (a thin grey box with its top
    at z = 0), optionally a circular wall of radius ``wall_radius_m`` (48
    thin boxes) and cylindrical ``obstacles`` ((x, y, radius) triples), and a
    free frame "robot" with the body box (``BODY_SIZE_M``, centre
    ``BODY_CENTER_HEIGHT_M`` above the floor) and the marker plate on its top.

    The marker plate is a thin ``Box`` with the PNG texture as its
    ("phong", "diffuse_map"): RenderEngineVtk maps the whole texture onto each
    face. On the +z face of an unrotated box the image's top edge lies
    towards the box's +y, so the plate is registered turned by -90 degrees
    about z: the image's top edge then faces the robot's +x (see
    :mod:`vision.marker`).

    Connect a planar pose (x, y, theta) to ``scene.pose_to_geometry``'s
    ``pose`` input (``add_marker_camera`` does). Uses ``scene_graph`` if
    given (it must be in ``builder``), else adds one; adds the VTK renderer
    if that scene graph has none of the camera's renderer name.
    """
    camera_config = camera_config or CameraConfig()
    marker_config = marker_config or MarkerConfig()
    if not floor_size_m > 0:
        raise ValueError(f"floor_size_m must be > 0; got {floor_size_m!r}")
    if wall_radius_m is not None and not wall_radius_m > 0:
        raise ValueError(f"wall_radius_m must be > 0 or None; got {wall_radius_m!r}")
    if scene_graph is None:
        scene_graph = builder.AddSystem(SceneGraph())
        scene_graph.set_name("marker_scene_graph")
    if not scene_graph.HasRenderer(camera_config.renderer_name):
        scene_graph.AddRenderer(
            camera_config.renderer_name, MakeRenderEngineVtk(RenderEngineVtkParams())
        )
    source_id = scene_graph.RegisterSource("marker_scene")
    ids = {}

    def anchored(name, X, shape, rgba, label):
        gid = scene_graph.RegisterAnchoredGeometry(
            source_id, GeometryInstance(X, shape, name)
        )
        scene_graph.AssignRole(source_id, gid, _perception(rgba, label))
        ids[name] = gid

    anchored(
        "floor",
        RigidTransform([0.0, 0.0, -0.01]),
        Box(floor_size_m, floor_size_m, 0.02),
        FLOOR_RGBA,
        1,
    )
    if wall_radius_m is not None:
        segments, thickness = 48, 0.03
        length = (
            2.0 * (wall_radius_m + thickness) * math.tan(math.pi / segments) + 0.002
        )
        for k in range(segments):
            angle = 2.0 * math.pi * k / segments
            r = wall_radius_m + 0.5 * thickness
            anchored(
                f"wall_{k}",
                RigidTransform(
                    RotationMatrix.MakeZRotation(angle),
                    [r * math.cos(angle), r * math.sin(angle), 0.5 * wall_height_m],
                ),
                Box(thickness, length, wall_height_m),
                WALL_RGBA,
                2,
            )
    for k, (ox, oy, radius) in enumerate(obstacles):
        anchored(
            f"obstacle_{k}",
            RigidTransform([ox, oy, 0.5 * obstacle_height_m]),
            Cylinder(radius, obstacle_height_m),
            OBSTACLE_RGBA,
            3,
        )

    frame_id = scene_graph.RegisterFrame(source_id, GeometryFrame("robot"))
    lx, ly, lz = BODY_SIZE_M
    body = scene_graph.RegisterGeometry(
        source_id,
        frame_id,
        GeometryInstance(
            RigidTransform([0.0, 0.0, BODY_CENTER_HEIGHT_M]),
            Box(lx, ly, lz),
            "robot_body",
        ),
    )
    scene_graph.AssignRole(source_id, body, _perception(BODY_RGBA, 10))
    ids["robot_body"] = body
    top = BODY_CENTER_HEIGHT_M + 0.5 * lz
    texture = str(write_marker_texture(marker_config))
    side = marker_config.total_side_m
    if side > min(lx, ly):
        raise ValueError(
            f"MarkerConfig: the marker plate ({side:.3f} m with its quiet zone) "
            f"does not fit on the {lx} x {ly} m top plate"
        )
    marker = scene_graph.RegisterGeometry(
        source_id,
        frame_id,
        GeometryInstance(
            RigidTransform(
                RotationMatrix.MakeZRotation(-0.5 * math.pi),
                [0.0, 0.0, top + 0.5 * marker_config.thickness_m],
            ),
            Box(side, side, marker_config.thickness_m),
            "marker",
        ),
    )
    scene_graph.AssignRole(
        source_id, marker, _perception(Rgba(1, 1, 1, 1), 11, texture)
    )
    ids["marker"] = marker

    pose_to_geometry = builder.AddSystem(PlanarPoseToGeometryPose(source_id, frame_id))
    pose_to_geometry.set_name("pose_to_geometry")
    builder.Connect(
        pose_to_geometry.get_output_port(), scene_graph.get_source_pose_port(source_id)
    )

    core = RenderCameraCore(
        camera_config.renderer_name,
        camera_config.camera_info(),
        ClippingRange(camera_config.near_m, camera_config.far_m),
        RigidTransform(),
    )
    sensor = builder.AddSystem(
        RgbdSensor(
            scene_graph.world_frame_id(),
            camera_config.X_WC(),
            ColorRenderCamera(core, False),
            DepthRenderCamera(
                core, DepthRange(camera_config.near_m, camera_config.far_m)
            ),
        )
    )
    sensor.set_name("ceiling_camera")
    builder.Connect(
        scene_graph.get_query_output_port(), sensor.query_object_input_port()
    )
    return MarkerScene(
        scene_graph=scene_graph,
        source_id=source_id,
        frame_id=frame_id,
        pose_to_geometry=pose_to_geometry,
        sensor=sensor,
        camera_config=camera_config,
        marker_config=marker_config,
        marker_height_m=marker_plane_height_m(marker_config),
        texture_path=texture,
        geometry_ids=ids,
    )
