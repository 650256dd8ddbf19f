"""Writing result folders: all or nothing."""

import contextlib
import json
import os
import shutil
import tempfile

import numpy as np


@contextlib.contextmanager
def output_directory(path):
    """Yields a temporary folder beside `path`; on success it replaces
    `path`, on failure it is removed and `path` is left as it was."""
    path = os.path.abspath(path)
    parent = os.path.dirname(path)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(dir=parent, prefix=f".{os.path.basename(path)}-")
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    os.chmod(tmp, 0o755)  # mkdtemp makes it private
    if os.path.isdir(path):
        shutil.rmtree(path)
    os.replace(tmp, path)


def write_json(path, data):
    with open(path, "w") as f:
        json.dump(data, f, indent=2, default=_to_builtin)
        f.write("\n")


def _to_builtin(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot serialize {type(value).__name__}")
