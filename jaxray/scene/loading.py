"""``load_scene``: one entry point for built-in scenes, YAML files, YAML dicts and Mitsuba XML."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .._errors import SceneError
from .builtin import BUILTIN_SCENES, builtin_scene
from .description import Scene
from .mitsuba_xml import load_mitsuba_xml
from .pbrt import load_pbrt
from .yaml_format import load_yaml, parse_scene_dict

#: Folder searched for ``<name>.yaml`` when ``load_scene`` gets a bare name that is not built in.
CONFIG_SCENES = Path(__file__).resolve().parents[2] / "configs" / "scenes"
YAML_SUFFIXES = (".yaml", ".yml")
XML_SUFFIXES = (".xml",)
PBRT_SUFFIXES = (".pbrt",)


def load_scene(
    scene: str | os.PathLike | Mapping[str, Any],
    *,
    data_dir: str | os.PathLike | None = None,
    variables: Mapping[str, Any] | None = None,
    base_dir: str | os.PathLike | None = None,
) -> Scene:
    """Load and validate a scene.

    ``scene`` is one of:

    * a built-in name (``"cornell-box"``; see :data:`jaxray.scene.builtin.BUILTIN_SCENES`);
    * the name of ``configs/scenes/<name>.yaml`` (``"bunny-in-box"``);
    * a path to a ``.yaml``/``.yml`` scene (format: ``docs/scene-format.md``), a Mitsuba 3 ``.xml``
      or a pbrt-v4 ``.pbrt`` (subset: :mod:`jaxray.scene.pbrt`);
    * a mapping with the YAML structure (relative mesh paths resolve against ``base_dir``, default cwd).

    ``data_dir`` overrides the data folder used for ``data:`` mesh paths (default: :mod:`jaxray.data`).
    ``variables`` overrides ``<default>`` values of a Mitsuba XML file (like ``mi.load_file(**kw)``).
    """
    if isinstance(scene, Mapping):
        if variables:
            raise SceneError("<dict>: variables= only applies to Mitsuba XML files")
        return parse_scene_dict(scene, source="<dict>", base_dir=base_dir, data_dir=data_dir)
    if not isinstance(scene, (str, os.PathLike)):
        raise SceneError(
            f"load_scene: expected a scene name, a path or a dict, got {type(scene).__name__}"
        )
    s = os.fspath(scene)
    path = Path(s)
    if isinstance(scene, str) and s in BUILTIN_SCENES:
        if variables:
            raise SceneError(f"{s}: variables= only applies to Mitsuba XML files")
        return builtin_scene(s)
    suffix = path.suffix.lower()
    if suffix not in YAML_SUFFIXES + XML_SUFFIXES + PBRT_SUFFIXES:
        candidate = CONFIG_SCENES / f"{s}.yaml"
        if isinstance(scene, str) and os.sep not in s and candidate.is_file():
            path, suffix = candidate, ".yaml"
        elif path.is_file():
            raise SceneError(
                f"{path}: cannot tell the scene format from the extension {suffix or '(none)'!r}; "
                f"expected {', '.join(YAML_SUFFIXES + XML_SUFFIXES + PBRT_SUFFIXES)}"
            )
        else:
            known = sorted(BUILTIN_SCENES) + sorted(p.stem for p in CONFIG_SCENES.glob("*.yaml"))
            import difflib

            close = difflib.get_close_matches(s, known, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise SceneError(
                f"{s}: no such scene file, built-in scene or configs/scenes entry; {hint}"
                f"known scenes: {', '.join(known)}"
            )
    if not path.is_file():
        raise SceneError(f"{path}: scene file does not exist")
    if suffix in XML_SUFFIXES:
        return load_mitsuba_xml(path, variables=dict(variables or {}))
    if variables:
        raise SceneError(f"{path}: variables= only applies to Mitsuba XML files")
    if suffix in PBRT_SUFFIXES:
        return load_pbrt(path)
    return load_yaml(path, data_dir=data_dir)
