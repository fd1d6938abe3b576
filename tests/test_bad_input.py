"""Bad input. Loader level: every file in tests/data/bad/*.yaml must raise SceneError whose message
starts with the file's path and contains each ``# expect:`` line of the file (the field path, the
line number and what was expected). Bad meshes are also checked through ``load_mesh`` directly, and
random corruptions of a valid scene dict must never escape as anything but SceneError.

CLI level: every scene file of the corpus (YAML, pbrt ``tests/data/bad/pbrt``, Mitsuba XML
``tests/data/bad/xml``, and ``tests/data/bad/cli``: files that load but cannot be rendered) run
through ``jaxray.cli.main`` in-process: exit code 2, exactly one line on stderr naming the file and
holding every expectation, no traceback, nothing on stdout, no output directory created."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxray._errors import SceneError
from jaxray.scene import load_mesh, load_scene
from jaxray.scene.mesh import validate_mesh

BAD = Path(__file__).parent / "data" / "bad"
BAD_YAML = sorted(BAD.glob("*.yaml"))


def _expectations(path: Path) -> list[str]:
    """``# expect: TEXT`` lines (YAML, pbrt) and ``<!-- expect: TEXT -->`` lines (XML)."""
    out = []
    for line in path.read_text().splitlines():
        if line.startswith("# expect:"):
            out.append(line.split("# expect:", 1)[1].strip())
        elif line.startswith("<!-- expect:") and line.rstrip().endswith("-->"):
            out.append(line.split("<!-- expect:", 1)[1].rstrip()[:-3].strip())
    return out


#: Every scene file of the corpus (mesh files are reached through the YAML files naming them).
CORPUS = sorted(
    [*BAD_YAML, *(BAD / "pbrt").glob("*.pbrt"), *(BAD / "xml").glob("*.xml")]
    + sorted((BAD / "cli").glob("*.yaml"))
)


def test_corpus_is_complete():
    """>= 50 bad scene files (the issue's minimum), each stating what its message must say."""
    assert len(CORPUS) >= 50, len(CORPUS)
    for p in CORPUS:
        assert _expectations(p), f"{p} has no expect line"


def test_every_bad_file_has_expectations():
    assert len(BAD_YAML) >= 30
    for p in BAD_YAML:
        assert _expectations(p), f"{p.name} has no '# expect:' line"


@pytest.mark.parametrize("path", BAD_YAML, ids=[p.stem for p in BAD_YAML])
def test_bad_yaml_raises_scene_error(path: Path):
    with pytest.raises(SceneError) as info:
        load_scene(path)
    msg = str(info.value)
    assert isinstance(info.value, ValueError)
    assert msg.startswith(str(path)), msg
    for expected in _expectations(path):
        assert expected in msg, f"{expected!r} not in {msg!r}"


@pytest.mark.parametrize(
    "name, expected",
    [
        ("empty.obj", "mesh is empty"),
        ("empty.ply", "mesh is empty"),
        ("nan.obj", "NaN or infinite"),
        ("inf.obj", "NaN or infinite"),
        ("index_out_of_range.obj", ":5: face index 5 refers to vertex 5"),
        ("negative_index.obj", ":4: face index -4"),
        ("zero_index.obj", "OBJ indices start at 1"),
        ("two_corner_face.obj", "face with 2 corners"),
        ("bad_number.obj", ":2: vertex line"),
        ("garbage.obj", "not a text OBJ file"),
        ("readme_text.obj", ":1: unsupported OBJ statement 'This'"),
        ("garbage.ply", "not a PLY file"),
        ("truncated.ply", "cannot read as PLY mesh"),
        ("quad.ply", "non-triangle faces"),
        ("negative_index.ply", "has an index out of range"),
        ("does_not_exist.ply", "does not exist"),
        ("not_a_mesh.txt", "expected one of ('.obj', '.ply'"),
    ],
)
def test_bad_mesh_file(name: str, expected: str):
    path = BAD / "meshes" / name
    with pytest.raises(SceneError) as info:
        load_mesh(path, where="scene.yaml: shapes[3].file")
    msg = str(info.value)
    assert msg.startswith("scene.yaml: shapes[3].file: "), msg
    assert name in msg and expected in msg, msg


@pytest.mark.parametrize(
    "vertices, faces, expected",
    [
        ([[0, 0, 0], [1, 0, 0]], [], "mesh is empty"),
        ([[0, 0], [1, 0], [1, 1]], [[0, 1, 2]], "vertices have shape (3, 2); expected (V, 3)"),
        ([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 1, 2, 0]], "expected triangles"),
        ([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 1, 3]], "expected 0 <= index < 3"),
        ([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, -1, 2]], "index out of range"),
        ([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 1.5, 2]], "expected integers"),
        ([[0, 0, 0], [1, 0, float("nan")], [1, 1, 0]], [[0, 1, 2]], "NaN or infinite"),
        ([[0, 0, "x"], [1, 0, 0], [1, 1, 0]], [[0, 1, 2]], "not numeric"),
    ],
)
def test_validate_mesh_rejects(vertices, faces, expected):
    with pytest.raises(SceneError, match="^inline: ") as info:
        validate_mesh(vertices, faces, where="inline")
    assert expected in str(info.value)


def test_missing_scene_file_and_unknown_name():
    with pytest.raises(SceneError, match=r"nope\.yaml: scene file does not exist"):
        load_scene(BAD / "nope.yaml")
    with pytest.raises(SceneError, match=r"did you mean 'cornell-box'\?"):
        load_scene("cornel-box")


def test_wrong_argument_type():
    with pytest.raises(SceneError, match="expected a scene name, a path or a dict"):
        load_scene(42)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ never a raw error
VALID = {
    "spp": 4,
    "accel": "bvh",
    "integrator": {"type": "path", "max_depth": 3},
    "camera": {
        "type": "perspective",
        "origin": [0, 0, -5],
        "target": [0, 0, 0],
        "up": [0, 1, 0],
        "fov": 45,
        "fov_axis": "y",
        "width": 8,
        "height": 8,
    },
    "materials": {"white": {"type": "diffuse", "reflectance": [0.8, 0.8, 0.8]}},
    "shapes": [
        {
            "type": "rectangle",
            "material": "white",
            "emitter": {"radiance": [1, 1, 1]},
            "to_world": [{"scale": 2}, {"rotate": {"axis": [0, 1, 0], "angle": 10}}],
        },
        {
            "type": "sphere",
            "center": [0, 0, 1],
            "radius": 0.5,
            "subdivisions": 1,
            "material": {"reflectance": 0.5},
        },
        {
            "type": "mesh",
            "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
            "faces": [[0, 1, 2]],
            "material": "white",
        },
    ],
    "lights": [{"type": "point", "position": [0, 1, 0], "intensity": [1, 1, 1]}],
}

_JUNK = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 3),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
    st.lists(st.integers(-2, 2), max_size=4),
    st.lists(st.text(max_size=2), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _paths(x, prefix=()):
    yield prefix
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _paths(v, prefix + (i,))


_ALL_PATHS = [p for p in _paths(VALID) if p]


def test_valid_dict_loads():
    scene = load_scene(VALID)
    assert scene.num_triangles == 2 + 80 + 1
    assert scene.source == "<dict>"


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(_ALL_PATHS), _JUNK)
def test_corrupted_dict_gives_scene_error_or_scene(path, junk):
    d = copy.deepcopy(VALID)
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = junk
    try:
        scene = load_scene(d)
    except SceneError as e:
        assert str(e).startswith("<dict>"), str(e)
    else:
        assert np.isfinite(scene.triangles()[0]).all()


# ------------------------------------------------------------------------------ CLI, in-process
@pytest.mark.parametrize("path", CORPUS, ids=[f"{p.parent.name}/{p.name}" for p in CORPUS])
def test_cli_bad_input_exits_2_with_one_message_and_writes_nothing(path, tmp_path, capsys):
    from jaxray.cli import EXIT_BAD_INPUT, main

    out = tmp_path / "out"
    rc = main(["render", str(path), "--out", str(out), "--no-progress"])
    cap = capsys.readouterr()
    assert rc == EXIT_BAD_INPUT == 2
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    msg = lines[0]
    assert msg.startswith("jaxray: error: "), msg
    assert path.name in msg, msg
    for expected in _expectations(path):
        assert expected in msg, f"{expected!r} not in {msg!r}"
    assert "Traceback" not in cap.err and "jax._src" not in cap.err
    assert cap.out == ""
    assert not out.exists()


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--spp", "-3"], "argument --spp: expected a positive integer, got -3"),
        (["--spp", "0"], "argument --spp: expected a positive integer, got 0"),
        (["--width", "0"], "argument --width: expected a positive integer, got 0"),
        (["--height", "many"], "argument --height: expected a positive integer, got 'many'"),
        (["--max-depth", "-1"], "argument --max-depth: expected a positive integer, got -1"),
    ],
)
def test_cli_absurd_arguments_exit_2(args, expected, tmp_path, capsys):
    from jaxray.cli import main

    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        main(["render", "cornell-box", "--out", str(out), "--no-progress", *args])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err
    assert not out.exists()


def test_cli_unreadable_scene_file(tmp_path, capsys):
    """A scene path that exists but cannot be read as a file (a directory named .yaml; running as
    root, permission bits would not stop a read)."""
    from jaxray.cli import main

    bad = tmp_path / "scene.yaml"
    bad.mkdir()
    out = tmp_path / "out"
    assert main(["render", str(bad), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0], err
    assert not out.exists()
