"""npz and MCAP exports of a stream with an unfilled gap: what each holds, and the npz says so."""

import json

import numpy as np
from mcap.reader import make_reader
from trainer_helpers import circle, obs

from cvarl.offboard.trainer.export import export_mcap, export_npz
from cvarl.offboard.trainer.store import Store


def test_the_npz_leaves_out_the_samples_past_a_gap_and_says_why(tmp_path):
    with Store(tmp_path / "t.db") as store:
        store.insert_batch([obs(q, ball=circle(q)) for q in (0, 1, 2, 3, 4, 6, 7, 8)])
        assert export_npz(store, "r1", tmp_path / "r1.npz", object_name="ball") == 5
        assert export_mcap(store, "r1", tmp_path / "r1.mcap", object_name=None) == (8, 0)
        store.insert_batch([obs(5, ball=circle(5), resend=True)])  # the gap is filled
        assert export_npz(store, "r1", tmp_path / "full.npz", object_name="ball") == 9
    with open(tmp_path / "r1.mcap", "rb") as f:
        seqs = [json.loads(m.data)["seq"] for _, _, m in make_reader(f).iter_messages()]
    assert seqs == [0, 1, 2, 3, 4, 6, 7, 8]
    with np.load(tmp_path / "r1.npz") as data:
        assert int(data["left_out"]) == 3 and data["y"].shape == (5, 2)
        np.testing.assert_allclose(data["y"], [circle(q) for q in range(5)])
        note = str(data["note"])
    assert note.startswith("3 stored samples left out: they follow an unfilled seq gap")
    assert "MCAP export holds every stored sample" in note
    with np.load(tmp_path / "full.npz") as data:
        assert int(data["left_out"]) == 0 and str(data["note"]) == ""
        np.testing.assert_allclose(data["y"], [circle(q) for q in range(9)])
