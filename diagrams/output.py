"""Result folders that never cost a user's files: the rules of every command
that writes one (simulate, plant, diagnose, study), in one place.

- An existing non-empty folder is refused unless `overwrite` is given; then
  the new results are written in a temporary folder beside it and swapped
  in only when complete (`systems.model.files.atomic_path`).
- A path that is a file, or whose parent cannot be written, is refused by
  `check_output_directory` before anything runs: call it first, then
  simulate, then write through `output_directory`.
- No temporary folder outlives the command, whether it succeeds, fails or
  is interrupted.
"""

import json
import os
import tempfile

import numpy as np

from systems.model.files import atomic_path, write_text_atomically

#: The files of a run's folder that several commands read and write.
LOGS = "logs.npz"
SCENARIO = "scenario.yaml"
PARAMETERS = "parameters.yaml"
SUMMARY = "summary.json"


def write_json(path, data):
    """`data` as indented JSON (numpy numbers and arrays as lists), written
    all or nothing."""
    write_text_atomically(path, json.dumps(data, indent=2, default=_to_builtin) + "\n")


def _to_builtin(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot serialize {type(value).__name__}")


def check_output_directory(path, overwrite: bool = False, option: str = "--out"):
    """Raises ValueError (one line naming `option` and what to change) unless
    a result folder can be written at `path`: not a file, not an existing
    non-empty folder (unless `overwrite`), not a folder that holds the
    current working directory, and the nearest existing parent a folder we
    may write in. Creates nothing."""
    shown = os.fspath(path)
    path = os.path.abspath(shown)
    if os.path.lexists(path) and not os.path.isdir(path):
        raise ValueError(f"{option} {shown}: is a file, not a folder")
    if os.path.isdir(path) and os.listdir(path):
        if not overwrite:
            raise ValueError(
                f"{option} {shown}: the folder exists and is not empty; "
                "give --overwrite to replace it (it is kept until the new "
                "results are complete), or choose another folder"
            )
        cwd = os.path.realpath(os.getcwd())
        real = os.path.realpath(path)
        if os.path.commonpath([cwd, real]) == real:
            raise ValueError(
                f"{option} {shown}: holds the current folder; --overwrite "
                "would replace it: choose a folder of its own"
            )
    parent = os.path.dirname(path)
    while not os.path.lexists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ValueError(f"{option} {shown}: {parent} is a file, not a folder")
    # os.access is not enough: it says yes to root on a read-only file
    # system. A probe that is removed at once is what writing will meet.
    try:
        os.rmdir(tempfile.mkdtemp(dir=parent, prefix=".mecanum-ftc-probe-"))
    except OSError as e:
        raise ValueError(
            f"{option} {shown}: cannot write in {parent} ({e.strerror})"
        ) from None


def output_directory(path, overwrite: bool = False, option: str = "--out"):
    """`check_output_directory`, then (context manager) a temporary folder
    beside `path` to write the results in; on success it replaces `path`
    (the previous folder is removed only after the new one is in place), on
    failure or interrupt it is removed and `path` is left as it was."""
    check_output_directory(path, overwrite, option)
    return atomic_path(path, directory=True)


def check_writable_directory(path, option: str):
    """Raises ValueError unless `path` is an existing folder whose files we
    may replace (`report DIR` rewrites the files of DIR)."""
    shown = os.fspath(path)
    if not os.path.isdir(path):
        what = "is a file, not a folder" if os.path.lexists(path) else "no such folder"
        raise ValueError(f"{option} {shown}: {what}")
    try:
        os.rmdir(tempfile.mkdtemp(dir=path, prefix=".mecanum-ftc-probe-"))
    except OSError as e:
        raise ValueError(
            f"{option} {shown}: cannot write in it ({e.strerror})"
        ) from None
