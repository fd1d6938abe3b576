"""The examples in the README and docs/scene-format.md load as written."""

import re
from pathlib import Path

import pytest
import yaml

import jaxray
from jaxray.data import data_path

ROOT = Path(__file__).resolve().parents[1]
#: The scene a fragment example (a block without ``shapes``) is loaded in.
FRAGMENT_BASE = {
    "camera": {"origin": [0, 2, 10], "target": [0, 0, 0], "fov": 40, "width": 8, "height": 8},
    "materials": {"white": {"type": "diffuse", "reflectance": [0.8, 0.8, 0.8]}},
    "shapes": [{"type": "rectangle", "material": "white", "to_world": [{"scale": 10}]}],
}


@pytest.mark.parametrize("doc", ["README.md", "docs/scene-format.md"])
def test_yaml_examples_load(doc, tmp_path):
    blocks = re.findall(r"```yaml\n(.*?)```", (ROOT / doc).read_text(), re.DOTALL)
    assert blocks, f"{doc} has no YAML example"
    for block in blocks:
        spec = yaml.safe_load(block)
        if "shapes" not in spec:  # a fragment (e.g. `lights:`): in a minimal lit scene
            spec = {**FRAGMENT_BASE, **spec}
        meshes = [s.get("file", "") for s in spec["shapes"]]
        if any(m.startswith("data:") for m in meshes) and not data_path("stanford").exists():
            pytest.skip("example needs the data folder (JAXRAY_DATA)")
        if any(m and not m.startswith("data:") for m in meshes):
            continue  # refers to the reader's own files
        scene = jaxray.load_scene(spec)
        assert scene.num_triangles > 0
