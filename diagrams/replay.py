"""A self-contained Meshcat replay (HTML) of a logged run."""

import math

import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, MeshcatAnimation, Rgba
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

_BODY_SIZE = (0.58, 0.38, 0.10)
_BODY_HEIGHT = 0.10        # centre of the body above the floor [m]


def write_replay(path, time, pose, wheel_angles, workspace, params,
                 goal=None, fps: float = 30.0, extra=None):
    """Writes `path` (HTML): robot body, four wheels turning, obstacles,
    workspace wall, path trail and goal marker, animated at `fps`.

    `extra(meshcat, animation, frame_of)` may add further objects (the
    camera of the vision loop, for example)."""
    meshcat = Meshcat()
    meshcat.Delete()
    meshcat.SetProperty("/Grid", "visible", False)
    r = params.wheel_radius_m
    meshcat.SetObject("robot/body", Box(*_BODY_SIZE), Rgba(1.0, 0.55, 0.0, 1))
    meshcat.SetObject("robot/top_plate", Box(0.2, 0.2, 0.004),
                      Rgba(0.1, 0.1, 0.1, 1))
    meshcat.SetTransform("robot/top_plate", RigidTransform(
        [0, 0, _BODY_SIZE[2] / 2 + 0.002]))
    for i, (px, py) in enumerate(params.wheel_positions_m):
        name = f"robot/wheel{i + 1}"
        meshcat.SetObject(f"{name}/rim", Cylinder(r, 0.045),
                          Rgba(0.2, 0.2, 0.2, 1))
        # a spoke shows the rotation
        meshcat.SetObject(f"{name}/spoke", Box(0.9 * 2 * r, 0.047, 0.012),
                          Rgba(0.9, 0.9, 0.9, 1))
        meshcat.SetTransform(name, RigidTransform(
            [px, py, r - _BODY_HEIGHT]))
    wall = workspace.radius
    meshcat.SetObject("workspace/wall", Cylinder(wall, 0.002),
                      Rgba(0.6, 0.8, 1.0, 0.25))
    meshcat.SetTransform("workspace/wall", RigidTransform(
        [workspace.center[0], workspace.center[1], -0.001]))
    for j, obstacle in enumerate(workspace.obstacles):
        meshcat.SetObject(f"workspace/obstacle{j + 1}",
                          Cylinder(obstacle.radius, 0.4), Rgba(0.8, 0.1, 0.1, 1))
        meshcat.SetTransform(f"workspace/obstacle{j + 1}", RigidTransform(
            [obstacle.center[0], obstacle.center[1], 0.2]))
    if goal is not None:
        meshcat.SetObject("goal", Box(0.3, 0.03, 0.01), Rgba(0.1, 0.7, 0.1, 1))
        meshcat.SetTransform("goal", RigidTransform(
            RotationMatrix.MakeZRotation(goal[2]), [goal[0], goal[1], 0.005]))
    trail = np.vstack([pose[:, 0], pose[:, 1], np.full(len(pose), 0.01)])
    meshcat.SetLine("trail", trail, 2.0, Rgba(0.1, 0.3, 0.9, 1))

    animation = MeshcatAnimation(fps)
    frames = np.arange(0.0, time[-1] + 1e-9, 1.0 / fps)
    indices = np.searchsorted(time, frames).clip(0, len(time) - 1)

    def frame_of(t):
        return int(round(t * fps))

    wheel_axis = RotationMatrix.MakeXRotation(math.pi / 2)
    for frame, k in enumerate(indices):
        x, y, theta = pose[k]
        animation.SetTransform(frame, "robot", RigidTransform(
            RotationMatrix.MakeZRotation(theta), [x, y, _BODY_HEIGHT]))
        for i, (px, py) in enumerate(params.wheel_positions_m):
            spin = RotationMatrix(RollPitchYaw(0, wheel_angles[k, i], 0))
            animation.SetTransform(frame, f"robot/wheel{i + 1}", RigidTransform(
                spin @ wheel_axis, [px, py, r - _BODY_HEIGHT]))
    if extra is not None:
        extra(meshcat, animation, frame_of)
    meshcat.SetAnimation(animation)
    html = meshcat.StaticHtml()
    with open(path, "w") as f:
        f.write(html)
