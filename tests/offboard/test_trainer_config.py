"""The trainer's config, keys and data export."""

import json
import os
import stat
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from trainer_helpers import circle, held_action, obs

from cvarl.offboard.trainer.config import load_trainer_config
from cvarl.offboard.trainer.export import check_modelled, export_mcap, export_npz
from cvarl.offboard.trainer.keyfiles import init_keys, load_signing_key
from cvarl.offboard.trainer.store import Store
from cvarl.shared.cli import main
from cvarl.shared.errors import ConfigError

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "trainer.toml"


def test_the_shipped_trainer_config_loads():
    config = load_trainer_config(DEPLOY)
    assert config.tasks == {"r1": "pass", "r2": "shoot"}
    assert config.refit.gate == "no_worse" and config.executor.kind == "local"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[refit]\ngate = 'sometimes'\n", "refit.gate: expected one of"),
        ("[tasks]\nr1 = 'dance'\n", "tasks.r1: expected one of"),
        ("[training]\nepisodes = 0\n", "training.episodes: expected an int >= 1"),
        ("[executor]\nkind = 'spark'\n", "executor.kind: expected one of"),
        ("[ingest]\nbatch_mx = 3\n", "unknown config key"),
        ("[tasks]\n'r/1' = 'shoot'\n", "robot id"),
        ("[training]\nworld = 'gpu'\n", "training.world: expected one of"),
        ("[training]\nlearner = 'tabular'\n", "set training.world = 'pymunk'"),
        ("[training]\nbatch_envs = 0\n", "training.batch_envs: expected an int >= 1"),
        (
            "[training.state_dims_max]\nbal = 4\n",
            r"training.state_dims_max: expected object names \(ball, goal, line, robot\) as keys, "
            "got 'bal'",
        ),
        ("[training]\nn_step = 0\n", "training.n_step: expected an int >= 1"),
        ("[training]\nworld = 'pymunk'\nn_step = 4\n", "n-step returns are the batched world's"),
        ("[training.by_task.goalie]\nlem = true\n", "training.by_task: expected tasks among"),
        ("[training.by_task.pass]\nlme = true\n", r"by_task\.pass: unknown knob\(s\) \['lme'\]"),
        (
            "[training.by_task.pass]\nguide_rate = 2\n",
            r"by_task\.pass: training\.guide_rate: expected",
        ),
    ],
)
def test_bad_trainer_configs_name_the_key(tmp_path, text, match):
    path = tmp_path / "trainer.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_trainer_config(path)


def test_a_tasks_knobs_change_its_robots_settings_only(tmp_path):
    path = tmp_path / "trainer.toml"
    text = "[training]\nepisodes = 300\nguide_rate = 0.3\n"
    path.write_text(text + "[training.by_task.pass]\nlem = true\nguide_rate = 0.0\n")
    training = load_trainer_config(path).training
    passer, shooter = training.for_task("pass"), training.for_task("shoot")
    assert (passer.lem, passer.guide_rate, passer.episodes) == (True, 0.0, 300)
    assert (shooter.lem, shooter.guide_rate, shooter.episodes) == (False, 0.3, 300)
    assert passer.by_task == {} == shooter.by_task


def test_a_missing_config_says_where_to_start(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"deploy/trainer\.toml"):
        load_trainer_config(tmp_path / "nope.toml")
    # An operator's command without --config during the demo: where the demo's config is said.
    assert main(["fleet", "status", "--config", str(tmp_path / "nope.toml")]) == 1
    said = "no such file; name the trainer's with --config ('cvarl demo' prints its own"
    assert said in capsys.readouterr().err


def test_keys_init_makes_a_private_key_only_the_owner_reads(tmp_path, capsys):
    assert main(["keys", "init", str(tmp_path / "k")]) == 0
    private = tmp_path / "k" / "trainer.key"
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    assert "PRIVATE KEY" not in capsys.readouterr().out
    load_signing_key(private)
    with pytest.raises(ConfigError, match="exists"):
        init_keys(tmp_path / "k")
    os.chmod(private, 0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        load_signing_key(private)


@pytest.fixture
def store(tmp_path):
    with Store(tmp_path / "t.db") as s:
        records = [
            obs(q, action=held_action(q), ball=None if q % 50 == 0 else circle(q))
            for q in range(1500)
        ]
        s.insert_batch(records)
        yield s


def test_npz_export_opens_in_identify(tmp_path, store, capsys):
    path = tmp_path / "r1.npz"
    assert export_npz(store, "r1", path, object_name="ball") == 1500
    with np.load(path) as data:
        np.testing.assert_array_equal(data["y"], data["y_ball"])
        assert data["u"].shape == (1500, 2) and np.isnan(data["y"][0]).all()
    with pytest.raises(ConfigError, match="streams \\['ball'\\]"):
        export_npz(store, "r1", tmp_path / "x.npz", object_name="goal")
    # The fixture's ball is a noiseless circle in one episode: identify reads the export,
    # finds y(t) an exact affine function of y(t-1) (order 2 at l = 1, log|R| = -inf) and
    # refuses it with its reasons, the same on every BLAS kernel, exit 1.
    assert main(["identify", str(path), "--l-max", "2"]) == 1
    out = capsys.readouterr().out
    assert "N = 1500, m = 2, q = 2" in out
    assert "chosen: l = 1, n = 2: log|R| = -inf" in out
    assert "warning (one_episode)" in out
    assert "refused (exact_fit): no model should be deployed" in out


def test_an_object_the_robots_models_do_not_use_is_refused_naming_those_they_do():
    check_modelled("r1", "pass", "ball")
    check_modelled("r3", None, "goal")  # a robot stored only: every streamed object
    check_modelled("r1", "pass", None)
    with pytest.raises(ConfigError, match=r"robot r1's models \(task pass\) are built from "):
        check_modelled("r1", "pass", "goal")


@pytest.mark.parametrize(
    ("fmt", "name", "said"),
    [
        ("npz", "robot", "robot r1's models (task shoot) are built from ['ball', 'goal']"),
        ("mcap", "robot", "robot r1's models (task shoot) are built from ['ball', 'goal']"),
        ("npz", "goal", "robot r1 streams ['ball']; pick one of them"),
        ("mcap", "goal", "robot r1 streams ['ball']; pick one of them"),
    ],
)
def test_data_export_refuses_an_object_it_cannot_give_and_writes_nothing(
    tmp_path, store, capsys, fmt, name, said
):
    config = tmp_path / "trainer.toml"
    config.write_text(
        f'[store]\npath = "{tmp_path / "t.db"}"\n[tasks]\nr1 = "shoot"\n', encoding="utf-8"
    )
    out = tmp_path / f"r1.{fmt}"
    argv = ["data", "export", "--robot", "r1", "--format", fmt, "--out", str(out)]
    assert main([*argv, "--object", name, "--config", str(config)]) == 1
    assert f"data export --object {name}: {said}" in capsys.readouterr().err
    assert not out.exists()
    assert main([*argv, "--object", "ball", "--config", str(config)]) == 0
    assert out.exists()


@pytest.mark.parametrize(
    "argv",
    [
        ("model", "list"),
        ("model", "push", "v1", "--robot", "r1"),
        ("model", "rollback", "--robot", "r1"),
        ("model", "pin", "--robot", "r1"),
        ("model", "unpin", "--robot", "r1"),
        ("model", "status"),
        ("fleet", "status"),
        ("data", "export", "--robot", "r1"),
    ],
    ids=" ".join,
)
def test_an_operators_command_makes_no_store_where_the_config_names_none(tmp_path, capsys, argv):
    db = tmp_path / "var" / "trainer.db"
    config = tmp_path / "trainer.toml"
    config.write_text(
        f'[store]\npath = "{db}"\n[zenoh]\nconnect = ["tcp/127.0.0.1:9"]\n', encoding="utf-8"
    )
    assert main([*argv, "--config", str(config)]) == 1
    said = f"trainer store {db}: no such file; the trainer makes it at its first start"
    assert said in capsys.readouterr().err
    assert not db.parent.exists()  # nothing made: not the store, not its folder


def test_mcap_export_holds_every_sample_as_json(tmp_path, store):
    path = tmp_path / "r1.mcap"
    assert export_mcap(store, "r1", path, object_name=None) == (1500, 0)
    with open(path, "rb") as f:
        messages = list(make_reader(f).iter_messages())
    assert len(messages) == 1500
    schema, channel, message = messages[7]
    assert channel.topic == "/cvarl/r1/obs" and channel.message_encoding == "json"
    assert schema.encoding == "jsonschema"
    body = json.loads(message.data)
    assert body["seq"] == 7 and body["objects"]["ball"]["y"] == pytest.approx(circle(7))
