"""Config loading: defaults, overrides, and errors that name key, file, line and the nearest key."""

import pytest
from pydantic import Field

from pipeline.config import StageConfig, apply_override, load_run_config, parse_override
from pipeline.errors import ConfigError


class Inner(StageConfig):
    energy: str = "cov"
    steps: int = Field(10, ge=1)


class Alpha(StageConfig):
    target_faces: int = Field(3000, gt=0)
    rounds: list[Inner] = [Inner()]


MODELS = {"alpha": Alpha}


def write(tmp_path, text, name="run.yaml"):
    path = tmp_path / name
    path.write_text(text)
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    return path


def test_defaults_and_input_relative_to_file(tmp_path):
    cfg = load_run_config(write(tmp_path, "input: m.obj\n"), MODELS)
    assert cfg.input == (tmp_path / "m.obj").resolve()
    assert cfg.name == "default"
    assert cfg.stages["alpha"].target_faces == 3000
    assert cfg.resolved()["alpha"]["rounds"][0]["energy"] == "cov"


def test_set_overrides_including_list_index(tmp_path):
    path = write(tmp_path, "input: m.obj\nalpha:\n  rounds:\n    - energy: cov\n")
    cfg = load_run_config(path, MODELS, ["alpha.target_faces=1200", "alpha.rounds.0.energy=comb"])
    assert cfg.stages["alpha"].target_faces == 1200
    assert cfg.stages["alpha"].rounds[0].energy == "comb"


def test_parse_override_types():
    assert parse_override("a.b=3") == (("a", "b"), 3)
    assert parse_override("a.b=0.5") == (("a", "b"), 0.5)
    assert parse_override("a.0.b=x") == (("a", 0, "b"), "x")
    d = {}
    apply_override(d, ("a", "b"), 1)
    assert d == {"a": {"b": 1}}


@pytest.mark.parametrize("text, needles", [
    ("input: m.obj\nalpha:\n  target_face: 10\n", ["line 3", "alpha.target_face", "target_faces"]),
    ("input: m.obj\nalpah:\n  target_faces: 10\n", ["line 2", "alpah", "alpha"]),
    ("input: m.obj\nalpha:\n  target_faces: lots\n", ["line 3", "alpha.target_faces", "lots"]),
    ("input: m.obj\nalpha:\n  target_faces: -5\n", ["line 3", "alpha.target_faces", "-5"]),
    ("input: m.obj\nalpha:\n  rounds:\n    - energy: cov\n      stpes: 3\n", ["line 5", "stpes", "steps"]),
    ("input: m.obj\nalpha: [1, 2\n", ["invalid YAML"]),
    ("- just\n- a list\n", ["mapping"]),
])
def test_config_errors_name_file_line_and_fix(tmp_path, text, needles):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_run_config(path, MODELS)
    message = str(info.value)
    assert str(path) in message or "invalid YAML" in message
    for needle in needles:
        assert needle in message, message
    assert "\n" not in message


def test_a_missing_input_mesh_is_an_input_error_naming_the_key(tmp_path):
    """Exit code 3 (input mesh), like `devfab inspect` of the same path, with the config line."""
    from pipeline.errors import MeshInputError

    path = write(tmp_path, "input: nothere.obj\n")
    with pytest.raises(MeshInputError) as info:
        load_run_config(path, MODELS)
    message = str(info.value)
    for needle in (str(path), "line 1", "nothere.obj", "does not exist"):
        assert needle in message, message
    assert info.value.exit_code == 3 and "\n" not in message


def test_override_errors_point_at_the_override(tmp_path):
    path = write(tmp_path, "input: m.obj\n")
    with pytest.raises(ConfigError, match=r"--set alpha.target_faces=0"):
        load_run_config(path, MODELS, ["alpha.target_faces=0"])
    with pytest.raises(ConfigError, match=r"did you mean 'target_faces'"):
        load_run_config(path, MODELS, ["alpha.target_facs=10"])


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_run_config(tmp_path / "nope.yaml", MODELS)


def test_a_stage_s_own_check_is_reported_as_its_sentence(tmp_path):
    """A stage's validator (here: two settings that exclude each other) reaches the user as its own
    sentence after the file, line and section, without pydantic's wording around it."""
    from pydantic import model_validator

    class Beta(StageConfig):
        a: float = 1.0
        b: float = 1.0

        @model_validator(mode="after")
        def _not_both_zero(self):
            if self.a == 0 and self.b == 0:
                raise ValueError("a and b cannot both be 0")
            return self

    path = write(tmp_path, "input: m.obj\nbeta:\n  a: 0\n  b: 0\n")
    with pytest.raises(ConfigError) as info:
        load_run_config(path, {"beta": Beta})
    assert str(info.value) == f"{path} line 2: beta: a and b cannot both be 0."
