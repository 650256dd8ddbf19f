"""`mecanum-ftc bench`: speed figures of the simulation, printed as JSON.

Two units: real-time factors (simulated over wall-clock seconds, with the
probes that gauge the host at the time), which drift with a shared host and
differ between machines, and instructions per simulated second counted by
valgrind's callgrind (`instructions_per_simulated_s`), which do not: the
same code gives the same counts on any x86-64 machine with this venv, so
two versions of the code can be compared across sessions and machines.
"""

import json
import os
import re
import shutil
import subprocess
import sys
import time

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (
    ConstantVectorSource,
    MatrixGain,
    TrajectorySource,
)

from diagrams.builders import add_plant
from diagrams.profiles import SLIP_DEMO_PERIOD_S, slip_demo_profile
from diagrams.simulation import SimulationConfig, make_simulator
from systems.model.parameters import YoubotParameters


def bench_plant(
    duration_s: float = 20.0,
    repeats: int = 3,
    simulation: SimulationConfig | None = None,
) -> dict:
    """The plant alone (torque trajectory -> plant, nothing logged) on the
    slip demonstration profile; best wall time of `repeats` runs."""
    periods = max(1, round(duration_s / SLIP_DEMO_PERIOD_S))
    torques = slip_demo_profile(periods)
    best = None
    for _ in range(repeats):
        builder = DiagramBuilder()
        plant = add_plant(builder, YoubotParameters())
        source = builder.AddSystem(TrajectorySource(torques))
        builder.Connect(source.get_output_port(), plant.GetInputPort("applied_torque"))
        simulation = (simulation or SimulationConfig()).validate()
        simulator = make_simulator(builder.Build(), simulation)
        simulator.Initialize()
        start = time.perf_counter()
        simulator.AdvanceTo(duration_s)
        wall = time.perf_counter() - start
        if best is None or wall < best["wall_time_s"]:
            integrator = simulator.get_integrator()
            plant_context = plant.GetMyContextFromRoot(simulator.get_context())
            best = {
                "sim_time_s": duration_s,
                "wall_time_s": round(wall, 4),
                "realtime_factor": round(duration_s / wall, 1),
                "mode_switches": plant.num_mode_switches(plant_context),
                "integrator_steps": integrator.get_num_steps_taken(),
                "derivative_evaluations": integrator.get_num_derivative_evaluations(),
                "integrator_accuracy": simulation.simulator_config.accuracy,
                "witness_accuracy": simulation.witness_accuracy,
                "integrator": type(integrator).__name__,
            }
    return best


def bench_closed_loop(
    name: str = "scenario1",
    repeats: int = 3,
    camera: bool = False,
    duration_s: float | None = None,
    roi: bool = True,
) -> dict:
    """Closed-loop real-time factor of a shipped scenario (best of
    `repeats`), logging included as `mecanum-ftc simulate` runs it; with
    `camera`, pose feedback through the rendered marker camera (`roi`:
    rendering windows around the marker, else whole frames), and the
    camera's estimate errors and detection rate."""
    from diagrams.closed_loop import simulate_scenario
    from diagrams.scenario import load_scenario

    scenario = load_scenario(name)
    scenario.camera.enabled = camera
    scenario.camera.sensor.roi = roi
    if duration_s is not None:
        scenario.duration_s = duration_s
    best = min(
        (simulate_scenario(scenario) for _ in range(repeats)),
        key=lambda run: run.wall_time_s,
    )
    result = {
        "scenario": name,
        "camera": camera,
        "sim_time_s": scenario.duration_s,
        "wall_time_s": round(best.wall_time_s, 4),
        "realtime_factor": round(scenario.duration_s / best.wall_time_s, 1),
        "mode_switches": best.mode_switches,
        "integrator_steps": best.logs.records["integrator_steps"],
    }
    if camera:
        from diagrams.analysis.scenario import camera_summary

        result["roi"] = roi
        result.update(
            {
                k: round(v, 6) if isinstance(v, float) else v
                for k, v in camera_summary(best.logs).items()
            }
        )
    return result


def python_probe_s(additions: int = 10**7) -> float:
    """Seconds a fixed pure-Python loop of `additions` additions takes: the
    machine's speed at the time. On a host that shares its CPUs the other
    figures drift with it (by up to 2x within an hour on the 2-core
    machine this project is developed on, where the probe took 0.52 to
    1.34 s): read them against it, and compare figures of one run."""
    start = time.perf_counter()
    total = 0
    for i in range(additions):
        total += i
    return round(time.perf_counter() - start, 3)


class _ProbeLag(LeafSystem):
    """Four first-order lags in Python, x_dot = (u - x) / T: the shape of
    this project's per-step work (a Python derivative behind C++ ports)."""

    def __init__(self):
        super().__init__()
        self._u = self.DeclareVectorInputPort("u", 4)
        self.DeclareContinuousState(4)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().value()
        derivatives.SetFromVector((self._u.Eval(context) - x) * 200.0)


#: The fixed step of `drake_probe_s` [s].
DRAKE_PROBE_STEP_S = 0.005


def drake_probe(steps: int) -> tuple[float, Simulator]:
    """One run of `drake_probe_s`: `steps` fixed 5 ms RK3 steps (from rest)
    of a C++ source and gain feeding `_ProbeLag`; (wall seconds of the
    steps, the Simulator after them)."""
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.ones(4)))
    gain = builder.AddSystem(MatrixGain(np.eye(4)))
    lag = builder.AddSystem(_ProbeLag())
    builder.Connect(source.get_output_port(), gain.get_input_port())
    builder.Connect(gain.get_output_port(), lag.get_input_port())
    simulator = Simulator(builder.Build())
    ApplySimulatorConfig(
        SimulatorConfig(
            integration_scheme="runge_kutta3",
            max_step_size=DRAKE_PROBE_STEP_S,
            use_error_control=False,
        ),
        simulator,
    )
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(steps * DRAKE_PROBE_STEP_S)
    return time.perf_counter() - start, simulator


def drake_probe_s(steps: int = 10_000, repeats: int = 3) -> float:
    """Seconds (best of `repeats`) that Drake's Simulator takes for `steps`
    fixed 5 ms RK3 steps of a C++ source and gain feeding `_ProbeLag`
    (`drake_probe`): Drake's and pybind11's dispatch plus a small Python
    callback, the cost that a closed-loop step is made of. It gauges a
    machine for these figures where `python_probe_s` does not: on the
    2-core machines seen so far, two with the same pure-Python speed ran
    the closed loop at speeds 2.2x apart (the same 189 million
    instructions a simulated second)."""
    return round(min(drake_probe(steps)[0] for _ in range(repeats)), 3)


#: Short and long simulated durations [s] per workload of the instruction
#: count; the plant's are whole periods of the slip demonstration's torque
#: profile (4 s).
INSTRUCTION_DURATIONS = {
    "closed_loop": (1.0, 6.0),
    "plant": (4.0, 8.0),
}

#: What the instruction count says when it cannot run.
NO_VALGRIND = "valgrind is not installed (Debian: apt-get install valgrind)"


def run_workload(name: str, duration_s: float) -> None:
    """One workload of the instruction count (in the child process under
    callgrind): the plant alone (`bench_plant`) or scenario 1's closed loop
    as `mecanum-ftc simulate` runs it, for `duration_s` simulated seconds."""
    if name == "plant":
        bench_plant(duration_s, repeats=1)
        return
    from diagrams.closed_loop import simulate_scenario
    from diagrams.scenario import load_scenario

    scenario = load_scenario("scenario1")
    scenario.duration_s = duration_s
    simulate_scenario(scenario)


def count_instructions(name: str, duration_s: float) -> int:
    """Instructions callgrind counts for one child run of a workload (one
    thread for OpenBLAS, a fixed hash seed)."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONHASHSEED="0")
    command = [
        "valgrind",
        "--tool=callgrind",
        "--callgrind-out-file=/dev/null",
        sys.executable,
        "-m",
        "diagrams.bench",
        "--workload",
        name,
        repr(duration_s),
    ]
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    match = re.search(r"Collected\s*:\s*(\d+)", done.stderr)
    if done.returncode != 0 or match is None:
        tail = "\n".join(done.stderr.splitlines()[-5:])
        raise RuntimeError(f"callgrind run of {name} ({duration_s} s) failed:\n{tail}")
    return int(match.group(1))


def instructions_per_simulated_s(workloads=tuple(INSTRUCTION_DURATIONS), echo=None):
    """Per workload, million instructions per simulated second: each runs
    twice in a child process under callgrind, for a short and a long
    duration (the same set-up and imports both times), and the difference
    of the counts over the difference of the durations is the figure.
    Under callgrind a workload runs about 50x slower. The camera loop is
    left out: its counts are not repeatable (the renderer's and OpenCV's
    threads; a 1 s run counted more than a 2 s one). Without valgrind:
    {"unavailable": NO_VALGRIND}. `echo` (a callable) gets each workload's
    figures as they come."""
    if shutil.which("valgrind") is None:
        return {"unavailable": NO_VALGRIND}
    figures = {}
    for name in workloads:
        short, long = INSTRUCTION_DURATIONS[name]
        counts = [count_instructions(name, d) for d in (short, long)]
        figures[name] = {
            "million_instructions_per_simulated_s": round(
                (counts[1] - counts[0]) / (long - short) / 1e6, 1
            ),
            "durations_s": [short, long],
            "instructions": counts,
        }
        if echo is not None:
            echo({name: figures[name]})
    return figures


def run_bench(duration_s: float = 20.0, repeats: int = 3) -> dict:
    from vision.camera_loop import benchmark_camera
    from vision.scene import CameraConfig

    probes_before = {
        "python_probe_s": python_probe_s(),
        "drake_probe_s": drake_probe_s(),
    }
    figures = {
        "plant": bench_plant(duration_s, repeats),
        "closed_loop": bench_closed_loop("scenario1", repeats),
        "camera_roi": benchmark_camera(2.0, CameraConfig(roi=True)),
        "camera_full_frame": benchmark_camera(2.0, CameraConfig(roi=False)),
        "closed_loop_camera": bench_closed_loop(
            "scenario1", 1, camera=True, duration_s=10.0
        ),
        "closed_loop_camera_whole_scenario": bench_closed_loop(
            "scenario1", 1, camera=True
        ),
        "closed_loop_camera_full_frame": bench_closed_loop(
            "scenario1", 1, camera=True, duration_s=10.0, roi=False
        ),
    }
    probes_after = {
        "python_probe_s": python_probe_s(),
        "drake_probe_s": drake_probe_s(),
    }
    probes = {
        name: {"before": probes_before[name], "after": probes_after[name]}
        for name in probes_before
    }
    return probes | figures | {"instructions": instructions_per_simulated_s()}


def main(args) -> int:
    print(json.dumps(run_bench(args.duration, args.repeats), indent=2))
    return 0


if __name__ == "__main__":  # a workload of `count_instructions`
    if len(sys.argv) != 4 or sys.argv[1] != "--workload":
        sys.exit("usage: python -m diagrams.bench --workload NAME DURATION_S")
    run_workload(sys.argv[2], float(sys.argv[3]))
