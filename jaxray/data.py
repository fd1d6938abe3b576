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


def data_dir() -> Path | None:
    """The data folder, or ``None`` when none is configured or found."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser()
    for candidate in (_REPO.parent / "shared" / "data", Path.cwd().parent / "shared" / "data"):
        if candidate.is_dir():
            return candidate
    return None


def has_data(*parts: str) -> bool:
    """Whether the data folder (or ``parts`` inside it) exists."""
    root = data_dir()
    return root is not None and root.joinpath(*parts).exists()


def data_path(*parts: str, data_dir_override: str | os.PathLike | None = None) -> Path:
    """``<data folder>/<parts...>``; raise :class:`SceneError` when there is no data folder.

    The path itself is not checked for existence (the mesh loader reports a missing file with the
    file name and the field that named it).
    """
    root = Path(data_dir_override) if data_dir_override is not None else data_dir()
    if root is None:
        raise SceneError(
            f"no data folder: set ${ENV_VAR} or create {_REPO.parent / 'shared' / 'data'} "
            f"(needed for {'/'.join(parts) or 'the data folder'})"
        )
    if not root.is_dir():
        raise SceneError(f"data folder {root} (from ${ENV_VAR}) does not exist or is not a folder")
    return root.joinpath(*parts)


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
