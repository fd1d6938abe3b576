"""Where the third-party data folder (meshes, reference scenes) lives.

The folder is found, in order, at:

1. ``$JAXRAY_DATA`` when that variable is set (used as given, even if it does not exist, so a wrong
   setting is reported instead of silently replaced);
2. ``<repo>/../shared/data`` when it exists (``<repo>`` is the folder holding the ``jaxray`` package);
3. ``<cwd>/../shared/data`` when it exists.

Scene files refer to it with the ``data:`` prefix (``file: data:stanford/bunny_bun_zipper.ply``).
"""

from __future__ import annotations

import os
from pathlib import Path

from ._errors import SceneError

ENV_VAR = "JAXRAY_DATA"
_REPO = Path(__file__).resolve().parent.parent
DEFAULT_DATA_DIR = _REPO.parent / "shared" / "data"


def data_dir() -> Path | None:
    """The data folder, or ``None`` when none is configured or found."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser()
    for candidate in (DEFAULT_DATA_DIR, Path.cwd().parent / "shared" / "data"):
        if candidate.is_dir():
            return candidate
    return None


def has_data(*parts: str) -> bool:
    """Whether the data folder (or ``parts`` inside it) exists."""
    root = data_dir()
    return root is not None and root.joinpath(*parts).exists()


def data_path(*parts: str) -> Path:
    """``<data folder>/<parts...>`` (not checked: test ``.exists()``, or use :func:`require_data`).

    Without any data folder this points into the default location ``<repo>/../shared/data``, so a
    caller's existence check fails cleanly instead of raising.
    """
    root = data_dir()
    return (root if root is not None else DEFAULT_DATA_DIR).joinpath(*parts)


def data_root(override: str | os.PathLike | None = None) -> Path:
    """The data folder (``override`` if given), checked: raise :class:`SceneError` if there is none."""
    root = Path(override).expanduser() if override is not None else data_dir()
    if root is None:
        raise SceneError(
            f"no data folder: set ${ENV_VAR} or create {DEFAULT_DATA_DIR} "
            "(needed to resolve a 'data:' path)"
        )
    if not root.is_dir():
        src = "data_dir=" if override is not None else f"${ENV_VAR}"
        raise SceneError(f"data folder {root} (from {src}) does not exist or is not a folder")
    return root


def require_data(*parts: str) -> Path:
    """For tests: the path of ``parts`` inside the data folder, or ``pytest.skip`` with the reason."""
    import pytest

    root = data_dir()
    if root is None:
        pytest.skip(f"needs the data folder (set ${ENV_VAR}); none found")
    path = root.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs {path} from the data folder (${ENV_VAR}={root}); not present")
    return path
