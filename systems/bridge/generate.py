"""Generates the Python LCM types of the bridge (`mecanum_lcm`) from the
.lcm files in lcmtypes/ with the lcm-gen of the `lcm` wheel:

    python -m systems.bridge.generate [OUT_DIR]

writes OUT_DIR/mecanum_lcm (default: beside this file, the committed copy;
`make lcm-types`). tests/test_lcm_types.py regenerates into a temporary
folder and compares."""

import pathlib
import shutil
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parent
LCM_FILES = sorted((HERE / "lcmtypes").glob("*.lcm"))
PACKAGE = "mecanum_lcm"


def lcm_gen() -> str:
    """The lcm-gen executable: beside this Python (the wheel installs it into
    the environment's bin/), else on PATH."""
    beside = pathlib.Path(sys.executable).parent / "lcm-gen"
    if beside.exists():
        return str(beside)
    found = shutil.which("lcm-gen")
    if found is None:
        raise FileNotFoundError("lcm-gen not found: pip install lcm (pyproject.toml)")
    return found


def generate(out_dir) -> pathlib.Path:
    """Writes out_dir/mecanum_lcm (replacing it); returns its path."""
    out_dir = pathlib.Path(out_dir)
    target = out_dir / PACKAGE
    if target.exists():
        shutil.rmtree(target)
    out_dir.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [lcm_gen(), "--python", "--ppath", str(out_dir), *map(str, LCM_FILES)],
        check=True,
        capture_output=True,
    )
    return target


if __name__ == "__main__":
    print(generate(sys.argv[1] if len(sys.argv) > 1 else HERE))
