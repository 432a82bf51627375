import os
import signal
import subprocess
import sys
import time

import pytest
from trainer_helpers import obs, write_trainer_toml

from cvarl.offboard.trainer.store import Store
from cvarl.onboard.config import SpoolConfig
from cvarl.onboard.models import ModelManager, ModelStore
from cvarl.onboard.spool import Spool
from cvarl.onboard.stream import Stream
from cvarl.shared.messages import encode
from cvarl.shared.zenoh_config import ZenohConfig

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(240)]


def start_trainer(config, log):
    return subprocess.Popen(
        [sys.executable, "-m", "cvarl.shared.cli", "trainer", "--config", str(config)],
        stdout=log,
        stderr=subprocess.STDOUT,
    )


def wait(predicate, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def stored(db):
    with Store(db) as store:
        return store.sample_count("r1")


def test_sigkilled_trainer_restarted_stores_every_sample_exactly_once(router, keys, tmp_path):
    config = write_trainer_toml(tmp_path, router[0])
    db = tmp_path / "trainer.db"
    store = ModelStore(tmp_path / "models", robot="r1", public_key=keys[1]).open()
    stream = Stream(
        robot="r1",
        zenoh_cfg=ZenohConfig(connect=(router[0],), retry_s=0.2),
        spool_cfg=SpoolConfig(resend_after_s=0.5, resend_max_hz=3000),
        spool=Spool(tmp_path / "spool", segment_records=200).open(),
        models=ModelManager(store),
    )
    seq = 0

    def produce(count):
        nonlocal seq
        for _ in range(count):
            stream.submit_obs("b1", seq, encode(obs(seq)))
            seq += 1
            time.sleep(0.001)

    with open(tmp_path / "trainer.log", "wb") as log, stream:
        assert stream.wait_connected(10.0)
        trainer = start_trainer(config, log)
        try:
            for _ in range(3):
                before = stored(db) if db.exists() else 0

                def ingesting(before=before):
                    produce(30)
                    return db.exists() and stored(db) > before

                assert wait(ingesting, 60.0), "the trainer never stored"
                produce(1500)  # streaming while the trainer ingests
                os.kill(trainer.pid, signal.SIGKILL)
                trainer.wait(10)
                produce(500)  # streaming while it is down
                trainer = start_trainer(config, log)
            produce(500)
            assert wait(lambda: stream.spool_stats.records == 0, 60.0)
        finally:
            trainer.send_signal(signal.SIGTERM)
            assert trainer.wait(30) == 0
    with Store(db) as s:
        seqs = [r[0] for r in s.db.execute("SELECT seq FROM samples ORDER BY seq")]
        assert seqs == list(range(seq))  # every one, once
        assert s.acks() == {("r1", "b1"): seq - 1}
        assert s.integrity_check() == "ok"
