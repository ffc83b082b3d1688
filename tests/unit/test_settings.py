"""Configuration: a TOML file plus FOLDCELL_* overrides; every mistake names its key."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.settings import ConfigError, load_settings, masked

EXAMPLE = '''
[cell]
name = "cell-7"
adapters = "zenoh"
[store]
url = "postgresql+psycopg://foldcell@db/foldcell"
[api]
port = 9000
[[api.tokens]]
token = "operator-secret-0123456789"
role = "operator"
[stages.fold]
max_attempts = 5
'''


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "foldcell.toml"
    path.write_text(text)
    return path


def test_the_file_sets_values_and_the_rest_keeps_its_defaults(tmp_path):
    s = load_settings(write(tmp_path, EXAMPLE), environ={})
    assert (s.cell.name, s.cell.adapters, s.api.port) == ("cell-7", "zenoh", 9000)
    assert s.stages.fold.max_attempts == 5
    assert s.stages.grasp.max_attempts == 3
    assert s.api.host == "127.0.0.1"


def test_environment_overrides_the_file_with_nested_keys(tmp_path):
    path = write(tmp_path, EXAMPLE)
    s = load_settings(path, environ={"FOLDCELL_API__PORT": "9100",
                                     "FOLDCELL_STAGES__FOLD__MAX_ATTEMPTS": "2"})
    assert (s.api.port, s.stages.fold.max_attempts) == (9100, 2)


def test_the_config_path_can_come_from_FOLDCELL_CONFIG(tmp_path):
    path = write(tmp_path, EXAMPLE)
    assert load_settings(None, environ={"FOLDCELL_CONFIG": str(path)}).cell.name == "cell-7"


@pytest.mark.parametrize(("text", "env", "named"), [
    ("[cell]\nadaptors = 'sim'\n", {}, "cell.adaptors: unknown key"),
    ("[cell]\nadapters = 'ros'\n", {}, "cell.adapters"),
    ("[stages.fold]\nmax_attempts = 0\n", {}, "stages.fold.max_attempts"),
    ("[stages.classify]\nsvm = '/no/such/svm.json'\n", {}, "stages.classify.svm"),
    ("[stages.classify]\nmin_confidence = 1.5\n", {}, "stages.classify.min_confidence"),
    ("[stages.classify]\nwrist_step_deg = 0\n", {}, "stages.classify.wrist_step_deg"),
    ("[api]\nport = 'eighty'\n", {}, "api.port"),
    ("[store]\nurl = 'mysql://x'\n", {}, "store.url"),
    ("[[api.tokens]]\ntoken = 'short'\nrole = 'operator'\n", {}, "api.tokens.0.token"),
    ("[[api.tokens]]\ntoken = 'long-enough-token-123'\nrole = 'admin'\n", {}, "api.tokens.0.role"),
    ("", {"FOLDCELL_API__PORT": "0"}, "api.port"),
    ("", {"FOLDCELL_CELL__COLOUR": "red"}, "cell.COLOUR: unknown key"),
])
def test_a_bad_key_or_value_is_an_error_that_names_it(tmp_path, text, env, named):
    with pytest.raises(ConfigError) as err:
        load_settings(write(tmp_path, text), environ=env)
    assert err.value.code == "config_invalid"
    assert named.lower() in err.value.message.lower()


def test_a_missing_or_malformed_file_is_an_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_settings(tmp_path / "nope.toml", environ={})
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_settings(write(tmp_path, "[cell\nname="), environ={})


def test_masked_hides_tokens(tmp_path):
    data = masked(load_settings(write(tmp_path, EXAMPLE), environ={}))
    assert data["api"]["tokens"] == [{"token": "********", "role": "operator"}]
    assert "operator-secret" not in str(data)


@pytest.mark.parametrize(("env", "named"), [
    ({"FOLDCELL_CELLS__NAME": "x"}, "FOLDCELL_CELLS__NAME"),
    ({"FOLDCELL_LOGLEVEL": "debug"}, "FOLDCELL_LOGLEVEL"),
    ({"FOLDCELL_API__TOKENS": "not json"}, "environment"),
])
def test_a_bad_environment_variable_is_an_error_too(env, named):
    with pytest.raises(ConfigError) as err:
        load_settings(None, environ=env)
    assert named in err.value.message


def test_masked_hides_the_database_password(tmp_path):
    path = write(tmp_path, "[store]\nurl = 'postgresql+psycopg://fc:hunter2@db:5432/fc'\n")
    shown = masked(load_settings(path, environ={}))["store"]["url"]
    assert "hunter2" not in shown
    assert shown.startswith("postgresql+psycopg://fc:")


def test_the_sim_mesh_default_matches_the_simulator():
    from adapters.sim.config import DEFAULT_MESH_VERTICES
    from app.settings import Settings

    assert Settings().sim.mesh_vertices == DEFAULT_MESH_VERTICES


def test_with_no_garment_svm_the_classify_stage_says_so_when_it_is_used(tmp_path,
                                                                         monkeypatch):
    from app.bootstrap import classify_settings
    from domain.errors import WeightsUnavailable

    monkeypatch.setattr("app.hanging_files.SHIPPED_SVM", "no_such_svm.json")

    settings = load_settings(write(tmp_path, "[stages.classify]\nmin_confidence = 0.7\n"),
                             environ={})
    config = classify_settings(settings)  # the worker starts: nothing is read yet
    assert config.min_confidence == 0.7
    assert (config.step_deg, config.limit_deg) == (10.0, 165.0)
    with pytest.raises(WeightsUnavailable, match="garment SVM"):
        config.classifier()


def test_a_garment_svm_that_cannot_be_read_stops_the_worker_at_start(tmp_path):
    from app.bootstrap import classify_settings
    from domain.errors import FoldcellError

    bad = tmp_path / "svm.json"
    bad.write_text("{not json")
    settings = load_settings(write(tmp_path, f"[stages.classify]\nsvm = '{bad}'\n"),
                             environ={})
    with pytest.raises(FoldcellError):
        classify_settings(settings)
