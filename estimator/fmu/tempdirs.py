"""The folders FMUs are extracted into (one per opened FMU: its binary is loaded from there).

:func:`extract_dir` makes one; :func:`remove` deletes it when its models are closed
(:func:`vdyn.estimator.fmu.close_models`), :func:`remove_all` deletes every folder still there.
``remove_all`` runs at interpreter exit (atexit) and is called by the gateway before its
``os._exit``, which skips atexit. The module imports no FMI code, so a shell can call it cheaply.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

PREFIX = "vdyn-fmu-"
_LIVE: set[Path] = set()


def extract_dir() -> Path:
    """A new empty folder (under the temporary directory, ``TMPDIR``) for one FMU."""
    path = Path(tempfile.mkdtemp(prefix=PREFIX))
    _LIVE.add(path)
    return path


def remove(path: Path) -> None:
    """Delete one extraction folder (nothing when already gone)."""
    _LIVE.discard(path)
    shutil.rmtree(path, ignore_errors=True)


def remove_all() -> None:
    """Delete every extraction folder of this process."""
    for path in list(_LIVE):
        remove(path)


atexit.register(remove_all)

__all__ = ["PREFIX", "extract_dir", "remove", "remove_all"]
