"""A self-contained Meshcat replay (HTML) of a logged run."""

import logging
import math

import numpy as np
from pydrake.geometry import (
    Box,
    Cylinder,
    Meshcat,
    MeshcatAnimation,
    MeshcatParams,
    Rgba,
    Sphere,
    SurfaceTriangle,
    TriangleSurfaceMesh,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from systems.model.files import write_text_atomically
from systems.model.parameters import BODY_CENTER_HEIGHT_M, BODY_SIZE_M

_CAMERA_BODY_SIZE = (0.16, 0.12, 0.08)  # along the camera's X, Y, Z [m]
_LENS_SIZE = (0.035, 0.05)  # radius, length [m]
# Magenta: no other object of the replay has it. Meshcat draws lines opaque
# whatever their alpha; only the footprint fill is translucent.
_CAMERA_RGBA = Rgba(0.85, 0.1, 0.85, 1.0)
_FOOTPRINT_FILL_RGBA = Rgba(0.85, 0.1, 0.85, 0.08)
_FOOTPRINT_Z = 0.003  # height of the drawn footprint outline [m]
# A wheel's Cylinder is drawn along z; its axle is the body's y.
_WHEEL_AXIS = RotationMatrix.MakeXRotation(math.pi / 2)

# Wheel status. A wheel's rim turns red from its fault; above the wheel,
# on the body's top, a red ball marks the failure (the truth) and a cyan
# post under it the diagnosis holding the wheel faulty (the fault_state the
# controller receives): failed and isolated, a red ball on a cyan post (a
# pin); failed, not (yet) isolated, the ball alone; a false isolation, the
# post alone. They stand up so that any view shows them; no other object
# is cyan.
_RIM_RGBA = Rgba(0.2, 0.2, 0.2, 1)
_FAILED_RGBA = Rgba(0.95, 0.05, 0.05, 1)
_BELIEVED_RGBA = Rgba(0.0, 0.8, 0.9, 1)
_FAILED_BALL_RADIUS_M = 0.05
_BELIEVED_POST = (0.025, 0.16)  # radius, length [m]


def visibility_keyframes(shown) -> list[tuple[int, bool]]:
    """(frame, visible) at frame 0 and at every frame where `shown` (one
    bool per animation frame) changes."""
    shown = np.asarray(shown, dtype=bool)
    changes = np.flatnonzero(shown[1:] != shown[:-1]) + 1
    return [(int(k), bool(shown[k])) for k in np.concatenate([[0], changes])]


def wheel_status_frames(
    frame_times, faulty_wheels=(), fault_time=None, believed=None
) -> dict[str, np.ndarray]:
    """Per wheel (1..4) and animation frame: ``failed`` (frames, 4), the
    injected fault of `faulty_wheels` from `fault_time` [s] on, and
    ``believed`` (frames, 4), the diagnosis's fault state (`believed`
    (frames, 4) sampled at the frames, > 0.5 = faulty; None: never)."""
    frame_times = np.asarray(frame_times, dtype=float)
    failed = np.zeros((len(frame_times), 4), dtype=bool)
    if fault_time is not None:
        for w in faulty_wheels:
            failed[:, int(w) - 1] = frame_times >= fault_time
    held = np.zeros_like(failed)
    if believed is not None:
        held = np.asarray(believed) > 0.5
    return {"failed": failed, "believed": held}


def camera_geometry(camera_config, floor_z: float = 0.0) -> dict:
    """What :func:`camera_overlay` draws, as world coordinates [m]:

    - ``centre`` (3,): the camera's optical centre, ``X_WC().translation()``;
    - ``corners`` (3, 4): the image corners (outer pixel edges) seen on the
      plane z = ``floor_z``, in ``CameraConfig.footprint`` order (top-left,
      top-right, bottom-right, bottom-left of the image);
    - ``frustum_start``, ``frustum_end`` (3, 4): the four frustum edges, from
      the centre to each corner (``SetLineSegments`` layout).
    """
    centre = np.asarray(camera_config.X_WC().translation(), dtype=float)
    xy = np.asarray(camera_config.footprint(floor_z), dtype=float)
    corners = np.vstack([xy.T, np.full(len(xy), float(floor_z))])
    return {
        "centre": centre,
        "corners": corners,
        "frustum_start": np.repeat(centre[:, None], corners.shape[1], 1),
        "frustum_end": corners.copy(),
    }


def camera_overlay(camera_config):
    """An ``extra`` callback for :func:`write_replay` that draws the ceiling
    camera (a `vision.scene.CameraConfig`), static, under "camera/": its
    body at ``X_WC`` with the lens towards the optical axis +z
    ("camera/body"), the four edges of its view frustum down to the floor
    ("camera/frustum"), and what it sees of the floor ("camera/footprint":
    the outline, and a faint fill), all from :func:`camera_geometry`."""
    geometry = camera_geometry(camera_config, 0.0)

    def draw(meshcat, animation, frame_of):
        meshcat.SetTransform("camera/body", camera_config.X_WC())
        meshcat.SetObject(
            "camera/body/housing", Box(*_CAMERA_BODY_SIZE), Rgba(0.3, 0.05, 0.3, 1.0)
        )
        radius, length = _LENS_SIZE
        meshcat.SetObject(
            "camera/body/lens", Cylinder(radius, length), Rgba(0.1, 0.1, 0.1, 1.0)
        )
        meshcat.SetTransform(
            "camera/body/lens",
            RigidTransform([0.0, 0.0, 0.5 * (_CAMERA_BODY_SIZE[2] + length)]),
        )
        meshcat.SetLineSegments(
            "camera/frustum",
            geometry["frustum_start"],
            geometry["frustum_end"],
            2.0,
            _CAMERA_RGBA,
        )
        outline = geometry["corners"].copy()
        outline[2] = _FOOTPRINT_Z
        meshcat.SetLine(
            "camera/footprint/outline",
            np.hstack([outline, outline[:, :1]]),
            3.0,
            _CAMERA_RGBA,
        )
        # Meshcat draws meshes double-sided: one winding suffices.
        fill = TriangleSurfaceMesh(
            [SurfaceTriangle(0, 1, 2), SurfaceTriangle(0, 2, 3)],
            list((outline - [[0.0], [0.0], [0.001]]).T),
        )
        meshcat.SetObject("camera/footprint/fill", fill, _FOOTPRINT_FILL_RGBA)

    return draw


LOOPBACK_HOST = "127.0.0.1"


def quiet_meshcat(host: str = LOOPBACK_HOST, port: int | None = None) -> Meshcat:
    """A `Meshcat` server listening on `host` (loopback unless a caller asks
    for more: Drake's default listens on every interface) and `port` (None:
    the first free one from 7000), without drake's "Meshcat listening for
    connections" log line: the static replay serves no one, and a live view
    prints its URL itself."""
    params = MeshcatParams()
    params.host = host
    params.port = port
    logger = logging.getLogger("drake")
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        return Meshcat(params)
    finally:
        logger.setLevel(level)


def draw_scene(meshcat: Meshcat, workspace, params, goal=None):
    """The static objects of a replay or live view: the robot ("robot": body,
    top plate, "robot/wheel1".."robot/wheel4" with a spoke that shows the
    rotation) at the origin, the workspace wall and obstacles
    ("workspace/...") and the goal marker ("goal"). Move the robot with
    :func:`robot_transforms`."""
    meshcat.SetProperty("/Grid", "visible", False)
    r = params.wheel_radius_m
    meshcat.SetObject("robot/body", Box(*BODY_SIZE_M), Rgba(1.0, 0.55, 0.0, 1))
    meshcat.SetObject("robot/top_plate", Box(0.2, 0.2, 0.004), Rgba(0.1, 0.1, 0.1, 1))
    meshcat.SetTransform(
        "robot/top_plate", RigidTransform([0, 0, BODY_SIZE_M[2] / 2 + 0.002])
    )
    for i, (px, py) in enumerate(params.wheel_positions_m):
        name = f"robot/wheel{i + 1}"
        meshcat.SetObject(f"{name}/rim", Cylinder(r, 0.045), _RIM_RGBA)
        # a spoke shows the rotation
        meshcat.SetObject(
            f"{name}/spoke", Box(0.9 * 2 * r, 0.047, 0.012), Rgba(0.9, 0.9, 0.9, 1)
        )
        meshcat.SetTransform(name, RigidTransform([px, py, r - BODY_CENTER_HEIGHT_M]))
    wall = workspace.radius
    meshcat.SetObject(
        "workspace/wall", Cylinder(wall, 0.002), Rgba(0.6, 0.8, 1.0, 0.25)
    )
    meshcat.SetTransform(
        "workspace/wall",
        RigidTransform([workspace.center[0], workspace.center[1], -0.001]),
    )
    for j, obstacle in enumerate(workspace.obstacles):
        meshcat.SetObject(
            f"workspace/obstacle{j + 1}",
            Cylinder(obstacle.radius, 0.4),
            Rgba(0.8, 0.1, 0.1, 1),
        )
        meshcat.SetTransform(
            f"workspace/obstacle{j + 1}",
            RigidTransform([obstacle.center[0], obstacle.center[1], 0.2]),
        )
    if goal is not None:
        meshcat.SetObject("goal", Box(0.3, 0.03, 0.01), Rgba(0.1, 0.7, 0.1, 1))
        meshcat.SetTransform(
            "goal",
            RigidTransform(
                RotationMatrix.MakeZRotation(goal[2]), [goal[0], goal[1], 0.005]
            ),
        )


def robot_transforms(params, pose, wheel_angles):
    """[(path, RigidTransform)] that put the robot of :func:`draw_scene` at
    `pose` (x, y, theta) with its wheels turned to `wheel_angles` (4,)."""
    x, y, theta = pose
    r = params.wheel_radius_m
    transforms = [
        (
            "robot",
            RigidTransform(
                RotationMatrix.MakeZRotation(theta), [x, y, BODY_CENTER_HEIGHT_M]
            ),
        )
    ]
    for i, (px, py) in enumerate(params.wheel_positions_m):
        spin = RotationMatrix(RollPitchYaw(0, wheel_angles[i], 0))
        transforms.append(
            (
                f"robot/wheel{i + 1}",
                RigidTransform(spin @ _WHEEL_AXIS, [px, py, r - BODY_CENTER_HEIGHT_M]),
            )
        )
    return transforms


def write_replay(
    path,
    time,
    pose,
    wheel_angles,
    workspace,
    params,
    goal=None,
    fps: float = 30.0,
    extra=None,
    *,
    faulty_wheels=(),
    fault_time=None,
    fault_state=None,
):
    """Writes `path` (HTML): robot body, four wheels turning, obstacles,
    workspace wall, path trail and goal marker, animated at `fps` (played
    once, holding the last frame).

    The wheels `faulty_wheels` (1..4) turn red at `fault_time` [s], with a
    red ball above them; `fault_state` ((n, 4), sampled at
    `time`: the diagnosis's belief) puts a cyan post above each wheel
    while it is held faulty (objects ``robot/wheel<i>/rim_failed``,
    ``robot/status<i>/failed``, ``robot/status<i>/believed``).

    `extra(meshcat, animation, frame_of)` may add further objects (the
    camera of the vision loop, for example)."""
    meshcat = quiet_meshcat()
    meshcat.Delete()
    draw_scene(meshcat, workspace, params, goal)
    trail = np.vstack([pose[:, 0], pose[:, 1], np.full(len(pose), 0.01)])
    meshcat.SetLine("trail", trail, 2.0, Rgba(0.1, 0.3, 0.9, 1))

    animation = MeshcatAnimation(fps)
    frames = np.arange(0.0, time[-1] + 1e-9, 1.0 / fps)
    indices = np.searchsorted(time, frames).clip(0, len(time) - 1)

    def frame_of(t):
        return int(round(t * fps))

    status = wheel_status_frames(
        frames,
        faulty_wheels,
        fault_time,
        None if fault_state is None else np.asarray(fault_state)[indices],
    )
    _draw_wheel_status(meshcat, animation, params, status)

    for frame, k in enumerate(indices):
        for name, transform in robot_transforms(params, pose[k], wheel_angles[k]):
            animation.SetTransform(frame, name, transform)
    if extra is not None:
        extra(meshcat, animation, frame_of)
    meshcat.SetAnimation(animation)
    write_text_atomically(path, meshcat.StaticHtml())


def _draw_wheel_status(meshcat, animation, params, status):
    """The objects of `write_replay`'s wheel status and their visibility
    over the frames (only for wheels that ever fail or are ever held
    faulty)."""
    r = params.wheel_radius_m
    top = BODY_SIZE_M[2] / 2  # the body's top, in the robot frame
    post_radius, post_length = _BELIEVED_POST
    # Above the wheel, moved inwards as far as the ball needs to stand over
    # the top.
    inset = np.subtract(BODY_SIZE_M[:2], 2 * _FAILED_BALL_RADIUS_M) / 2
    for i, (px, py) in enumerate(params.wheel_positions_m):
        failed, believed = status["failed"][:, i], status["believed"][:, i]
        px, py = np.clip([px, py], -inset, inset)
        wheel = f"robot/wheel{i + 1}"
        marker = f"robot/status{i + 1}"
        if failed.any():
            meshcat.SetObject(
                f"{wheel}/rim_failed", Cylinder(1.02 * r, 0.046), _FAILED_RGBA
            )
            meshcat.SetObject(
                f"{marker}/failed", Sphere(_FAILED_BALL_RADIUS_M), _FAILED_RGBA
            )
            meshcat.SetTransform(
                f"{marker}/failed",
                RigidTransform([px, py, top + post_length + _FAILED_BALL_RADIUS_M]),
            )
            for path, shown in (
                (f"{wheel}/rim", ~failed),
                (f"{wheel}/rim_failed", failed),
                (f"{marker}/failed", failed),
            ):
                _animate_visibility(meshcat, animation, path, shown)
        if believed.any():
            meshcat.SetObject(
                f"{marker}/believed",
                Cylinder(post_radius, post_length),
                _BELIEVED_RGBA,
            )
            meshcat.SetTransform(
                f"{marker}/believed",
                RigidTransform([px, py, top + post_length / 2]),
            )
            _animate_visibility(meshcat, animation, f"{marker}/believed", believed)


def _animate_visibility(meshcat, animation, path, shown):
    """`path` shown in the frames where `shown` holds (and as the scene
    stands before the animation starts, at frame 0)."""
    keyframes = visibility_keyframes(shown)
    meshcat.SetProperty(path, "visible", keyframes[0][1])
    for frame, visible in keyframes:
        animation.SetProperty(frame, path, "visible", visible)
