"""The README's reference sections, generated from the code.

``python -m diagrams.docs`` rewrites the generated blocks of README.md (each
between ``<!-- BEGIN name -->`` and ``<!-- END name -->``) and the example
parameter file `EXAMPLE_PARAMETERS`; ``python -m diagrams.docs --check``
changes nothing and exits 1 naming what is stale (tests/test_docs.py runs
it).

- ``scenario-fields``: every field of a scenario file, from the dataclasses
  of `diagrams.scenario` and the configs they hold: type, unit, default and
  meaning. The meaning is the field's ``#:`` comment, or its bullet in the
  class docstring (``- ``name``: ...``); the unit is a bracketed unit in it
  (``[s]``), or else the name's suffix (``_s``, ``_m``, ``_deg`` ...).
- ``outputs``: the files each command writes (`diagrams.report`) and every
  key of logs.npz with its columns and units (`diagrams.analysis.logs`).
"""

import argparse
import ast
import dataclasses
import importlib.resources
import inspect
import pathlib
import re
import sys
import textwrap
import types
import typing

from pydrake.common.yaml import yaml_dump_typed

from diagrams import report
from diagrams.analysis.logs import RECORDS, SIGNALS
from diagrams.analysis.scenario import RUN_END_AND_STRIKE_KEYS
from diagrams.fault_matrix import FAULT_MATRIX_FILES
from diagrams.scenario import ScenarioConfig
from diagrams.viz.figures import CAMERA_FIGURES, PLANT_FIGURES, SCENARIO_FIGURES
from systems.model.parameters import YoubotParameters

README = pathlib.Path(__file__).resolve().parent.parent / "README.md"

#: The shipped example parameter file (package data of `diagrams`).
EXAMPLE_PARAMETERS = importlib.resources.files("diagrams") / "parameters/youbot.yaml"

#: Drake's SimulatorConfig documents few of its fields in pydrake; these
#: say what its fields do (Drake's C++ documentation of SimulatorConfig and
#: IntegratorBase).
_EXTERNAL_DOCS = {
    "SimulatorConfig": {
        "integration_scheme": "the integrator, one of "
        "pydrake.systems.analysis.GetIntegrationSchemes() "
        '("runge_kutta3", "implicit_euler", ...)',
        "max_step_size": "largest integration step [s]",
        "accuracy": "the integrator's target accuracy (error control)",
        "use_error_control": "error-controlled variable steps (false: fixed "
        "steps of max_step_size)",
        "start_time": "time of the context at the start [s]",
        "target_realtime_rate": "pace the simulation at this multiple of "
        "real time (0: as fast as possible)",
        "publish_every_time_step": "deprecated by Drake; leave false",
    }
}

_UNITS = {
    "m",
    "s",
    "rad",
    "deg",
    "Hz",
    "N",
    "N m",
    "N m s/rad",
    "kg",
    "kg m^2",
    "m/s",
    "m/s^2",
    "m^2/s",
    "rad/s",
    "rad/s^2",
    "1/s",
    "1/s^2",
    "px",
    "J",
    "W",
    "V",
    "ohm",
    "N m/A",
}

#: Units by the suffix of a field's name (longest suffix first).
_SUFFIX_UNITS = (
    ("_radps", "rad/s"),
    ("_NmpA", "N m/A"),
    ("_kgm2", "kg m^2"),
    ("_mps2", "m/s^2"),
    ("_mps", "m/s"),
    ("_Nms", "N m s/rad"),
    ("_Nm", "N m"),
    ("_ohm", "ohm"),
    ("_kg", "kg"),
    ("_rad", "rad"),
    ("_deg", "deg"),
    ("_hz", "Hz"),
    ("_px", "px"),
    ("_m", "m"),
    ("_s", "s"),
    ("_V", "V"),
)


# ------------------------------------------------------------ field docs
def _fields(cls):
    """(name, type) of a dataclass or a pydrake config struct."""
    if dataclasses.is_dataclass(cls):
        hints = typing.get_type_hints(cls)
        return [(f.name, hints[f.name]) for f in dataclasses.fields(cls)]
    return [(f.name, f.type) for f in cls.__fields__]


def _is_config(t) -> bool:
    return isinstance(t, type) and (
        dataclasses.is_dataclass(t) or hasattr(t, "__fields__")
    )


def _config_in(t):
    """The config type a field holds (itself, in ``X | None`` or in
    ``list[X]``), and whether it is a list; (None, False) for plain
    values."""
    if _is_config(t):
        return t, False
    args = typing.get_args(t)
    if typing.get_origin(t) is list and args and _is_config(args[0]):
        return args[0], True
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        configs = [a for a in args if _is_config(a)]
        if len(configs) == 1:
            return configs[0], False
    return None, False


def _docstring_bullets(doc: str):
    """The ``- ...`` items of a docstring, continuation lines joined."""
    bullets, current = [], None
    for line in doc.splitlines():
        stripped = line.strip()
        if stripped.startswith("- "):
            current = [stripped[2:]]
            bullets.append(current)
        elif current is not None and stripped and line.startswith("  "):
            current.append(stripped)
        else:
            current = None
    return [" ".join(b) for b in bullets]


def _bullet_units(cls) -> dict[str, str]:
    """The units the class docstring's bullets give their fields
    (``- ``width``, ``height`` [px]: ...``)."""
    units = {}
    for bullet in _docstring_bullets(inspect.getdoc(cls) or ""):
        head, sep, _ = bullet.partition(": ")
        pending = []
        for name, unit in re.findall(r"``(\w+)``|\[([^\]]+)\]", head if sep else ""):
            if name:
                pending.append(name)
            else:
                units.update(dict.fromkeys(pending, unit))
                pending = []
    return units


def field_docs(cls) -> dict[str, str]:
    """What each field of `cls` means: its ``#:`` comment, else its bullet
    in the class docstring, else (for Drake's configs) `_EXTERNAL_DOCS`."""
    docs = dict(_EXTERNAL_DOCS.get(cls.__name__, {}))
    for bullet in _docstring_bullets(inspect.getdoc(cls) or ""):
        head, sep, text = bullet.partition(": ")
        if sep:
            docs.update(dict.fromkeys(re.findall(r"``(\w+)``", head), text))
    if not dataclasses.is_dataclass(cls):
        return docs
    lines, _ = inspect.getsourcelines(cls)
    tree = ast.parse(textwrap.dedent("".join(lines)))
    for node in tree.body[0].body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            comment, k = [], node.lineno - 2
            while k >= 0 and lines[k].strip().startswith("#:"):
                comment.insert(0, lines[k].strip()[2:].strip())
                k -= 1
            if comment:
                docs[node.target.id] = " ".join(comment)
    return docs


def field_unit(name: str, doc: str) -> str:
    """A bracketed unit in `doc` (each comma-separated part a unit), else
    the unit of `name`'s suffix, else "-"."""
    for group in re.findall(r"\[([^\]]+)\]", doc):
        parts = [p.strip() for p in group.split(",")]
        if all(p in _UNITS for p in parts):
            return group
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return "-"


# ------------------------------------------------------- scenario fields
@dataclasses.dataclass
class FieldRow:
    path: str
    type: str
    unit: str
    default: str
    description: str
    section: bool = False


def _type_name(t) -> str:
    text = getattr(t, "__name__", None) if not typing.get_args(t) else None
    text = text or str(t)
    text = re.sub(r"\b[\w.]+\.(\w+)", r"\1", text)
    return text.replace("NoneType", "None").replace(" | None", " or null")


def _yaml_value(value) -> str:
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = f"{value:.6g}"
        return text if any(c in text for c in ".einf") else text + ".0"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    return str(value)


def _summary_line(cls) -> str:
    """The first paragraph of `cls`'s own docstring ("" for the signature
    that dataclasses make up)."""
    doc = cls.__doc__ or ""
    if doc.startswith(cls.__name__ + "("):
        return ""
    return " ".join(inspect.cleandoc(doc).split("\n\n")[0].split())


def config_rows(cls, instance=None, prefix: str = "") -> list[FieldRow]:
    """A row per field of the config `cls` (values from `instance`,
    default: `cls()`), nested configs expanded under ``prefix.name.``
    (``name[].`` for lists of them)."""
    instance = cls() if instance is None else instance
    docs, units = field_docs(cls), _bullet_units(cls)
    rows = []
    for name, t in _fields(cls):
        value = getattr(instance, name)
        doc = docs.get(name, "")
        sub, is_list = _config_in(t)
        path = prefix + name
        if sub is None:
            rows.append(
                FieldRow(
                    path,
                    _type_name(t),
                    units.get(name) or field_unit(name, doc),
                    _yaml_value(value),
                    doc,
                )
            )
            continue
        doc = doc or _summary_line(sub)
        if is_list:
            default = "[]" if not value else f"{len(value)} entries"
            rows.append(
                FieldRow(path, f"list of {sub.__name__}", "", default, doc, True)
            )
            rows += config_rows(sub, sub(), path + "[].")
        else:
            default = "unset" if value is None else ""
            rows.append(FieldRow(path, sub.__name__, "", default, doc, True))
            rows += config_rows(sub, sub() if value is None else value, path + ".")
    return rows


def scenario_rows() -> list[FieldRow]:
    return config_rows(ScenarioConfig)


def _cell(text: str) -> str:
    return text.replace("``", "`").replace("|", "\\|").replace("\n", " ")


def scenario_fields_markdown() -> str:
    lines = [
        "Generated from the dataclasses by `python -m diagrams.docs` (a test "
        "fails when this table is stale). A YAML key missing from a scenario "
        "file keeps its default; the sections (**bold**) are nested mappings, "
        "`[]` marks the fields of each list entry.",
        "",
        "| field | type | unit | default | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for row in scenario_rows():
        path = f"**`{row.path}`**" if row.section else f"`{row.path}`"
        default = f"`{row.default}`" if row.default and not row.section else row.default
        lines.append(
            f"| {path} | {_cell(row.type)} | {_cell(row.unit)} | "
            f"{_cell(default)} | {_cell(row.description)} |"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------- outputs
def _file_rows(files: dict) -> list[str]:
    return [f"| `{name}` | {_cell(what)} |" for name, what in files.items()]


def outputs_markdown() -> str:
    scenario_files = dict(report.SCENARIO_FILES)
    figures = {name: f"figure: {what}" for name, what in SCENARIO_FIGURES.items()} | {
        name: f"figure, with the camera: {what}"
        for name, what in CAMERA_FIGURES.items()
    }
    lines = [
        "Generated by `python -m diagrams.docs`; a test checks it against the "
        "files and logs.npz of real runs.",
        "",
        "`simulate SCENARIO --out DIR`:",
        "",
        "| file | contents |",
        "| --- | --- |",
        *_file_rows(scenario_files | figures),
        "",
        "`plant --out DIR`:",
        "",
        "| file | contents |",
        "| --- | --- |",
        *_file_rows(
            dict(report.PLANT_FILES)
            | {name: f"figure: {what}" for name, what in PLANT_FIGURES.items()}
        ),
        "",
        "`robot SCENARIO --lcm-url URL --out DIR` and `drive SCENARIO "
        "--lcm-url URL --out DIR` (README, Running on a robot) write what "
        "`simulate` writes (the robot from its plant, the drive from its "
        "measured signals) and:",
        "",
        "| file | contents |",
        "| --- | --- |",
        *_file_rows(report.HARDWARE_FILES),
        "",
        "| key | written by | meaning |",
        "| --- | --- | --- |",
        *[
            f"| `{key}` | {who} | {_cell(what)} |"
            for key, (who, what) in report.HARDWARE_SUMMARY_KEYS.items()
        ],
        "",
        "`diagnose --out DIR`:",
        "",
        "| file | contents |",
        "| --- | --- |",
        *_file_rows(report.DIAGNOSIS_FILES),
        "",
        "`fault-matrix --out DIR`:",
        "",
        "| file | contents |",
        "| --- | --- |",
        *_file_rows(FAULT_MATRIX_FILES),
        "",
        "`report DIR` rewrites summary.json, the figures and (for a scenario) "
        "replay.html of a `simulate` or `plant` folder from its logs.npz and "
        "scenario.yaml (or parameters.yaml); of a `fault-matrix` folder, each "
        "case's summary and figure, fault_matrix.json and table.txt from the "
        "cases' scenario.yaml and logs.npz.",
        "",
        "The keys of `logs.npz` (`numpy.load`, or "
        "`diagrams.analysis.logs.Logs.load`): `time` (n,) [s], the sample "
        "times; each signal time-major, (n, columns); wheels 1..4 = "
        "front-left, front-right, rear-left, rear-right.",
        "",
        "| key | columns [unit] | logged by | meaning |",
        "| --- | --- | --- | --- |",
        "| `time` | t [s] | simulate, plant | sample times (every log_period_s "
        "for simulate; every integrator step for plant) |",
    ]
    commands = {"scenario": "simulate", "plant": "plant"}
    for key, signal in SIGNALS.items():
        runs = ", ".join(commands[r] for r in signal.runs)
        if signal.only:
            runs += f" (with {signal.only})"
        lines.append(
            f"| `{key}` | {_cell(', '.join(signal.columns))} | {runs} | "
            f"{_cell(signal.description)} |"
        )
    lines += [
        "",
        "The records of the run (`record_<name>` in logs.npz, `Logs.records[name]`):",
        "",
        "| record | unit | logged by | meaning |",
        "| --- | --- | --- | --- |",
    ]
    for key, (unit, runs, what) in RECORDS.items():
        lines.append(
            f"| `record_{key}` | {unit} | "
            f"{', '.join(commands[r] for r in runs)} | {_cell(what)} |"
        )
    lines += [
        "",
        "summary.json's keys of the run's end and of the faults' strike "
        "(`diagrams.analysis.scenario.RUN_END_AND_STRIKE_KEYS`; a study's "
        "rows hold them as columns, nested keys joined with dots; `float?` "
        "may be null):",
        "",
        "| key | type | meaning |",
        "| --- | --- | --- |",
    ]
    for key, (kind, what) in RUN_END_AND_STRIKE_KEYS.items():
        lines.append(f"| `{key}` | {kind} | {_cell(what)} |")
    return "\n".join(lines)


# ---------------------------------------------------- example parameters
def example_parameters_yaml() -> str:
    """The shipped example parameter file: every field of YoubotParameters
    at its default, each under its comment."""
    docs = field_docs(YoubotParameters)
    out = [
        "# The youBot base's parameters (SI units), every field at the default",
        "# of systems.model.parameters.YoubotParameters. Copy and edit it:",
        "#   mecanum-ftc plant --params diagrams/parameters/youbot.yaml",
        "# or use it as the robot: section of a scenario file. Missing keys keep",
        "# their defaults. Generated by `python -m diagrams.docs`.",
    ]
    unset = {
        name
        for name, _ in _fields(YoubotParameters)
        if getattr(YoubotParameters(), name) is None
    }

    def comment(name):
        text, unit = docs[name], field_unit(name, docs[name])
        if unit != "-" and f"[{unit}]" not in text:
            text += f" [{unit}]"
        return ["", *("# " + l for l in textwrap.wrap(text, 76))]

    for line in yaml_dump_typed(YoubotParameters()).splitlines():
        key = line.split(":", 1)[0]
        if not line.startswith(("-", " ")) and key in docs:
            out += comment(key)
        out.append(line)
    for name in sorted(unset):
        out += [*comment(name), f"# {name}: null"]
    return "\n".join(out) + "\n"


# ------------------------------------------------------------- the blocks
#: Generated README blocks by name.
BLOCKS = {
    "scenario-fields": scenario_fields_markdown,
    "outputs": outputs_markdown,
}


def _block_pattern(name: str) -> re.Pattern:
    return re.compile(
        rf"(<!-- BEGIN {re.escape(name)} -->\n)(.*?)(<!-- END {re.escape(name)} -->)",
        re.S,
    )


def render_readme(text: str) -> str:
    """`text` with every generated block replaced by its current content."""
    for name, make in BLOCKS.items():
        pattern = _block_pattern(name)
        if not pattern.search(text):
            raise ValueError(f"README has no block {name!r}")
        content = make() + "\n"
        text = pattern.sub(lambda m, c=content: m.group(1) + c + m.group(3), text)
    return text


def stale(readme=README, parameters=EXAMPLE_PARAMETERS) -> list[str]:
    """The generated files that differ from what the code gives."""
    out = []
    text = pathlib.Path(readme).read_text()
    if render_readme(text) != text:
        out.append(str(readme))
    path = pathlib.Path(str(parameters))
    if not path.is_file() or path.read_text() != example_parameters_yaml():
        out.append(str(path))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m diagrams.docs", description=__doc__
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="change nothing; exit 1 if a generated file is stale",
    )
    args = parser.parse_args(argv)
    if args.check:
        old = stale()
        for path in old:
            print(f"stale: {path} (run python -m diagrams.docs)", file=sys.stderr)
        return 1 if old else 0
    README.write_text(render_readme(README.read_text()))
    path = pathlib.Path(str(EXAMPLE_PARAMETERS))
    path.parent.mkdir(exist_ok=True)
    path.write_text(example_parameters_yaml())
    return 0


if __name__ == "__main__":
    sys.exit(main())
