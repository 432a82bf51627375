import sqlite3
from collections import Counter

import numpy as np
import pytest
from trainer_helpers import circle, obs

from cvarl.offboard.trainer.dataset import robot_arrays
from cvarl.offboard.trainer.health import (
    end_refit,
    last_refits,
    last_telemetry,
    rejections_by_category,
    samples_at_last_refit,
    start_refit,
)
from cvarl.offboard.trainer.store import (
    MIGRATIONS,
    SCHEMA_VERSION,
    EpisodeRules,
    ModelRow,
    Store,
    StoreError,
)


@pytest.fixture
def store(tmp_path):
    with Store(tmp_path / "t.db") as s:
        yield s


def test_repeated_and_reordered_records_are_stored_once_and_the_ack_is_contiguous(store):
    first = store.insert_batch([obs(s) for s in (0, 1, 3, 3, 5)])
    assert first.moved == {("r1", "b1"): 1}
    assert first.stored["r1"] == 4 and first.duplicates["r1"] == 1
    second = store.insert_batch([obs(s, resend=True) for s in (1, 2, 4, 0)])
    assert second.moved == {("r1", "b1"): 5}
    assert second.stored["r1"] == 2 and second.duplicates["r1"] == 2
    rows = store.db.execute("SELECT seq FROM samples ORDER BY seq").fetchall()
    assert [r[0] for r in rows] == [0, 1, 2, 3, 4, 5]
    assert store.robots()[0]["stored"] == 6 and store.robots()[0]["duplicates"] == 3


def test_acks_survive_a_reopen_and_later_copies_are_still_duplicates(tmp_path):
    path = tmp_path / "t.db"
    with Store(path) as s:
        s.insert_batch([obs(q) for q in range(10)] + [obs(12)])
    with Store(path) as s:
        assert s.acks() == {("r1", "b1"): 9}
        again = s.insert_batch([obs(q) for q in (5, 12, 10, 11)])
        assert again.duplicates["r1"] == 2 and again.moved == {("r1", "b1"): 12}
        assert s.sample_count("r1") == 13 and s.integrity_check() == "ok"


def test_boots_are_acked_separately(store):
    result = store.insert_batch([obs(0, boot="a"), obs(0, boot="b"), obs(1, boot="b")])
    assert result.moved == {("r1", "a"): 0, ("r1", "b"): 1}


def test_a_dropped_spool_gap_moves_the_ack_and_counts_the_loss(store):
    store.insert_batch([obs(s) for s in (0, 1, 2, 7, 8)])
    assert store.skip_lost("r1", "b1", 5) == 4  # 3, 4 lost; 5, 6 may still come
    assert store.skip_lost("r1", "b1", 7) == 8
    assert store.db.execute("SELECT lost FROM boots").fetchone()[0] == 4
    assert store.skip_lost("r1", "b1", 3) is None


def test_episodes_split_at_terminal_events_seq_gaps_and_pauses(tmp_path):
    rules = EpisodeRules(terminal_events=frozenset({"goal"}), max_gap_s=0.5)
    with Store(tmp_path / "t.db", rules=rules) as s:
        records = [obs(q, reward=0.0) for q in range(5)]
        records.append(obs(5, event="goal", reward=1.0))
        records += [obs(q) for q in range(6, 9)]
        records.append(obs(9, t_s=2.0))  # a pause of 1.7 s
        s.insert_batch(records)
        s.skip_lost("r1", "b1", 12)  # 10, 11 lost: the next sample starts an episode
        s.insert_batch([obs(12, t_s=2.1), obs(13, t_s=2.13)])
        episodes = [
            (e["first_seq"], e["last_seq"], e["event"], e["closed"]) for e in s.episodes("r1")
        ]
    assert episodes == [(0, 5, "goal", 1), (6, 8, None, 1), (9, 9, None, 1), (12, 13, None, 0)]


def test_robot_arrays_keep_stream_order_visibility_and_episodes(store):
    records = [obs(q, ball=None if q % 4 == 0 else circle(q)) for q in range(20)]
    records[9] = obs(9, event="goal", reward=1.0, ball=circle(9))
    store.insert_batch(records[::-1])
    arrays = robot_arrays(store, "r1")
    assert len(arrays) == 20 and arrays.y["ball"].shape == (20, 2)
    assert np.isnan(arrays.y["ball"][[0, 4, 8]]).all()
    np.testing.assert_allclose(arrays.y["ball"][5], circle(5))
    assert list(arrays.episode) == [0] * 10 + [1] * 10
    assert arrays.terminal[9] and arrays.terminal.sum() == 1 and arrays.reward[9] == 1.0


def test_models_and_deployments(store):
    row = ModelRow(
        version=store.next_version(),
        robot="r1",
        parent=None,
        created_s=1.0,
        task="shoot",
        objects={"ball": {"l": 2, "n": 4}},
        training={"samples": 9},
        evaluation={"success": 0.5},
        success=0.5,
        sha256="ab" * 32,
        path="/x",
    )
    store.add_model(row)
    assert store.model(1) == row and store.next_version() == 2
    with pytest.raises(StoreError, match="version 1 exists"):
        store.add_model(row)
    store.add_deployment("r1", 1, "pushed", "")
    assert store.active_version("r1") is None
    store.add_deployment("r1", 1, "installed", "installed v1")
    assert store.active_version("r1") == 1
    with pytest.raises(sqlite3.IntegrityError):
        store.add_deployment("r1", 1, "exploded", "")


def test_a_store_from_a_newer_cvarl_is_refused(tmp_path):
    path = tmp_path / "t.db"
    with Store(path) as s:
        s.db.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION + 1,))
    with pytest.raises(StoreError, match="newer cvarl"):
        Store(path).open()


def test_a_version_1_store_is_migrated_with_its_rows_kept(tmp_path):
    path = tmp_path / "t.db"
    db = sqlite3.connect(path)  # what a cvarl of schema version 1 left
    db.executescript(MIGRATIONS[0])
    db.executescript(
        "CREATE TABLE schema_version (version INTEGER NOT NULL);"
        "INSERT INTO schema_version VALUES (1);"
        "INSERT INTO robots (robot, first_seen_s, last_seen_s, rejected) VALUES ('r1', 1, 2, 3);"
        "INSERT INTO models VALUES (4, 'r1', NULL, 1.0, 'pass', '{}', '{\"samples\": 700}', "
        "'{}', 0.5, 'ab', 'p');"
        "INSERT INTO boots (robot, boot, first_seen_s) VALUES ('r1', 'b0', 1);"
        "INSERT INTO samples VALUES ('r1', 'b0', 0, 0.5, 1.0, 3, 0.0, 0.0, 'stop', 0, NULL, "
        "X'80', NULL, NULL);"
    )
    db.close()
    with Store(path) as store:
        version = store.db.execute("SELECT version FROM schema_version").fetchone()[0]
        assert version == SCHEMA_VERSION == 4
        (sample,) = store.iter_samples("r1")  # stored before ObsAction.restart: read 0
        assert (sample["seq"], sample["mode"], sample["restart"]) == (0, "stop", 0)
        assert store.robots()[0]["rejected"] == 3 and store.models()[0].version == 4
        assert samples_at_last_refit(store) == {"r1": 700}  # from the model, no refit rows
        assert rejections_by_category(store) == {} and last_telemetry(store) == {}
        end_refit(store, start_refit(store, "r1", 5, 900), "failed", "no data")
        assert samples_at_last_refit(store) == {"r1": 900}
        assert last_refits(store)["r1"].outcome == "failed"
        store.count_rejected("r1", "bad", Counter(invalid=2, not_finite=1))
        store.count_rejected("r1", "worse", Counter(invalid=1))
        assert rejections_by_category(store) == {"r1": Counter(invalid=3, not_finite=1)}
        assert store.robots()[0]["rejected"] == 7


def test_a_file_that_is_not_a_database_is_refused(tmp_path):
    path = tmp_path / "t.db"
    path.write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(StoreError, match="not a cvarl store"):
        Store(path).open()
    assert path.read_bytes() == b"not sqlite at all" * 100


def test_a_robots_long_reason_is_kept_to_1000_characters(store):
    """A robot's reply names its reason; a hostile or broken one must not fill the store."""
    row = store.add_deployment("r1", 1, "rejected", "x" * 10_000_000)
    assert len(row.reason) == 1000 and store.deployments("r1")[0].reason == row.reason
