"""Every bench's quick form runs and ends with its figures as one JSON object.

A bench is a script in ``bench/`` whose name does not start with ``_`` (those are the
modules and tools the benches use). Running each here keeps them from rotting: a bench
that crashes, or whose ``--json`` line is not a JSON object of figures, fails the suite.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
SCRIPTS = sorted(p for p in BENCH.glob("*.py") if not p.name.startswith("_"))


def test_the_bench_folder_has_benches():
    assert len(SCRIPTS) >= 6, SCRIPTS


@pytest.mark.timeout(180)
@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_quick_form_runs_and_prints_its_figures(script, tmp_path):
    done = subprocess.run(
        [sys.executable, str(script), "--quick", "--json"],
        capture_output=True,
        text=True,
        timeout=170,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    assert isinstance(figures, dict) and figures, done.stdout[-1000:]
