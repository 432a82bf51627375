"""Typed config fields: every TOML loader checks each value against its field's type hint.

The cases listed in issue 22 ("Bad input, fuzzed") stay here, each through the loader its
command uses, with the exact message a user sees.
"""

from dataclasses import dataclass, field
from typing import Any

import pytest

from cvarl.offboard.trainer.config import load_trainer_config
from cvarl.onboard.commands import load_config
from cvarl.shared.config import from_mapping, load_toml
from cvarl.shared.errors import ConfigError
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet import load_fleet_config


def _sim(path):
    return load_toml(path, SimConfig)


ISSUE_CASES = [
    # (loader, TOML text, the exact message)
    (_sim, '[field]\nwidth_m = "wide"\n', "field.width_m: expected float, got 'wide'"),
    (_sim, "[field]\nwidth_m = true\n", "field.width_m: expected float, got True"),
    (load_config, 'robot = "r1"\n[camera]\nsource = 0\n', "camera.source: expected str, got 0"),
    (
        load_config,
        'robot = "r1"\n[camera]\nfps = "thirty"\n',
        "camera.fps: expected float, got 'thirty'",
    ),
    (load_config, 'robot = "r1"\n[models]\nkeep = 2.5\n', "models.keep: expected int, got 2.5"),
    (load_config, "[models]\nkeep = 3\n", "robot: required key missing"),
]


@pytest.mark.parametrize(("loader", "text", "message"), ISSUE_CASES)
def test_issue_cases_are_refused_by_name(tmp_path, loader, text, message):
    path = tmp_path / "config.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        loader(path)
    assert str(caught.value) == message


MORE_CASES = [
    (_sim, "[field]\nlines_m = [[1, 2, 3]]\n", r"^field\.lines_m\[0\]: expected a list \["),
    (_sim, '[field]\nlines_m = [[1, 2, 3, "x"]]\n', r"^field\.lines_m\[0\]\[3\]: expected float"),
    (_sim, "[ball]\nradius_m = nan\n", r"^ball\.radius_m: expected a finite float, got nan"),
    (_sim, "field = 3\n", r"^field: expected a table, got 3"),
    (_sim, "[physics]\nsubsteps = 2.0\n", r"^physics\.substeps: expected int, got 2\.0"),
    (_sim, "[physics]\nball_out_on_wall = 1\n", r"^physics\.ball_out_on_wall: expected bool"),
    (load_config, 'robot = "r1"\n[link]\nbaud = true\n', r"^link\.baud: expected int"),
    (load_config, 'robot = "r1"\n[link]\nbaud = 3\n', r"^link\.baud: expected an int in"),
    (load_config, 'robot = "r1"\n[link]\nttl_ms = 3.5\n', r"^link\.ttl_ms: expected int \(or"),
    (load_config, 'robot = "r1"\n[blobs.ball]\nhsv_min = [1, 2]\n', r"^blobs\.ball\.kind, "),
    (load_config, 'robot = "r1"\n[zenoh]\nconnect = "tcp/x"\n', r"^zenoh\.connect: expected a"),
    (load_trainer_config, "[tasks]\nr1 = 3\n", r"^tasks\.r1: expected str, got 3"),
    (load_trainer_config, "tasks = 3\n", r"^tasks: expected a table"),
    (
        load_trainer_config,
        "[training.state_dims_max]\nball = 1.5\n",
        r"^training\.state_dims_max\.ball: expected int, got 1\.5",
    ),
    (
        load_fleet_config,
        '[[robots]]\nid = 3\nrole = "passer"\n',
        r"^robots\[0\]\.id: expected str, got 3",
    ),
]


@pytest.mark.parametrize(("loader", "text", "pattern"), MORE_CASES)
def test_wrong_types_name_their_dotted_key(tmp_path, loader, text, pattern):
    path = tmp_path / "config.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=pattern):
        loader(path)


def test_integers_become_floats_and_lists_tuples(tmp_path):
    path = tmp_path / "sim.toml"
    path.write_text("[field]\nwidth_m = 5\nlines_m = [[0, -1, 0, 1]]\n")
    config = load_toml(path, SimConfig)
    assert config.field.width_m == 5.0 and isinstance(config.field.width_m, float)
    assert config.field.lines_m == ((0.0, -1.0, 0.0, 1.0),)


def test_the_shipped_configs_still_load():
    assert load_config("deploy/robots/r1.toml").robot == "r1"
    assert load_config("deploy/robots/r2.toml").robot == "r2"
    assert load_trainer_config("deploy/trainer.toml").tasks


@dataclass(frozen=True, kw_only=True)
class _Typed:
    anything: Any = None
    table: dict[str, float] = field(default_factory=dict)
    pair: tuple[int, str] = (1, "a")
    maybe: float | None = None


def test_from_mapping_on_plain_mappings():
    config = from_mapping(_Typed, {"anything": [1], "table": {"a": 1}, "pair": [2, "b"]})
    assert config == _Typed(anything=[1], table={"a": 1.0}, pair=(2, "b"))
    assert from_mapping(_Typed, {"maybe": None}).maybe is None
    with pytest.raises(ConfigError, match=r"^table\.a: expected float, got 'x'"):
        from_mapping(_Typed, {"table": {"a": "x"}})
    with pytest.raises(ConfigError, match=r"^table key: expected str, got 1"):
        from_mapping(_Typed, {"table": {1: 2.0}})
    with pytest.raises(ConfigError, match=r"^_Typed: expected a table, got \[1\]"):
        from_mapping(_Typed, [1])
    with pytest.raises(ConfigError, match=r"unknown config key\(s\) 3"):
        from_mapping(_Typed, {3: 1})
