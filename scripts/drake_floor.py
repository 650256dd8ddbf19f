"""The fastest the closed loop could run on this machine with its present
diagram: Drake's and pybind11's share of a step, measured.

    python scripts/drake_floor.py

Runs the closed loop of scenario 1 (60 s, without and then with the ceiling
camera over 10 s) as `mecanum-ftc bench` does, then again in this process
with the numerics of the two heavy Python systems made free: the plant's
solve reads its state and its input and computes nothing (the solution
stays zero, so the robot rests at its start), and the controller's law
returns zero torques. Everything else runs as before: the same diagram,
ports, events, integrator steps (one per controller sample), witness
functions, monitor, logging and camera frames. The floor's real-time factor
is therefore an upper bound on what faster numerics alone (compiled kernels
included) can reach; the diagram itself costs the rest. Prints JSON.
"""

import contextlib
import json

import numpy as np

from diagrams.bench import bench_closed_loop, drake_probe_s, python_probe_s


@contextlib.contextmanager
def numerics_free():
    """Within the block, the plant's solve and the controller's law are
    their cheapest stand-ins (see the module doc); restored after it."""
    from systems.control.navigation_controller import NavigationFunctionController
    from systems.plant.slip_plant import MecanumSlipPlant

    zeros = np.zeros(4)
    saved = MecanumSlipPlant._solve, NavigationFunctionController._law
    # Its inputs (state, mode, torque) are still read (_solve_inputs).
    MecanumSlipPlant._solve = lambda plant, x, index, tau, out: None
    NavigationFunctionController._law = lambda controller, setup, p, v: zeros
    try:
        yield
    finally:
        MecanumSlipPlant._solve, NavigationFunctionController._law = saved


def _figures(label: str) -> dict:
    loop = bench_closed_loop("scenario1", repeats=3)
    camera = bench_closed_loop("scenario1", 1, camera=True, duration_s=10.0)
    return {
        f"closed_loop_{label}": {
            k: loop[k] for k in ("realtime_factor", "wall_time_s", "integrator_steps")
        },
        f"closed_loop_camera_{label}": {
            k: camera[k]
            for k in (
                "realtime_factor",
                "wall_time_s",
                "integrator_steps",
                "camera_frame_ms_median",
            )
        },
    }


def main():
    figures = {"python_probe_s": python_probe_s(), "drake_probe_s": drake_probe_s()}
    figures |= _figures("as_shipped")
    with numerics_free():
        figures |= _figures("numerics_free")
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
