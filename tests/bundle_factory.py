"""Build estimators and bundles with known contents for tests (shared and onboard)."""

from __future__ import annotations

import numpy as np

from cvarl.shared.bundle import Estimator, ModelBundle, layout_state_count, make_bundle, sign_bundle
from cvarl.shared.features import FEATURE_NAMES

PAPER_EDGES = (-1.0, 1.0)


def random_estimator(name, kind=None, *, l=2, n=2, seed=0, scale=0.05, edges=PAPER_EDGES):
    kind = kind or name
    q = len(FEATURE_NAMES[kind])
    rng = np.random.default_rng(seed)
    width = l * (2 + q)
    return Estimator(
        object=name,
        kind=kind,
        m=2,
        q=q,
        l=l,
        n=n,
        U_n=rng.normal(size=(n, width)) * scale,
        p_mean=rng.normal(size=width) * 10.0,
        edges=np.tile(np.asarray(edges, dtype=float), (n, 1)),
    )


def random_bundle(
    *, robot="r1", version=1, objects=None, seed=0, key=None, q_table=None
) -> ModelBundle:
    objects = objects or (
        random_estimator("ball", seed=seed),
        random_estimator("goal", seed=seed + 1, n=1),
    )
    rng = np.random.default_rng(seed)
    if q_table is None:
        q_table = rng.normal(size=(layout_state_count(objects), 7))
    bundle = make_bundle(
        version=version,
        robot=robot,
        task="shoot",
        objects=objects,
        q_table=q_table,
        metrics={"success_rate": 0.8, "episodes": 100, "note": "test"},
        key_id="test-key",
        created_s=1_700_000_000.0 + version,
    )
    return sign_bundle(bundle, key) if key is not None else bundle
