"""Onboard latency: frame (640 x 480 BGR) -> features -> action -> DRIVE bytes, per stage.

Frames are rendered by the simulator from random poses facing the goal (ball, goal, line
and the other robot in view in most of them) and cycled. Stages:

- ``features``: :meth:`cvarl.onboard.blobs.BlobExtractor.extract`;
- ``action``: state + greedy action + history push (:class:`cvarl.shared.policy.Policy`,
  a ball + goal model with l = 3, n = 2 each);
- ``drive``: the DRIVE frame's bytes (:func:`cvarl.firmware_bridge.protocol.encode_frame`);
- ``record`` (not in the total): building and encoding the ObsAction for the stream;
- ``action_tiles`` (not in the total): the same for a ``tiles`` bundle
  (:class:`cvarl.shared.policies.TilePolicy`), deciding every frame;
- ``action_mlp`` (not in the total): the same for an ``mlp`` bundle (the student,
  :class:`cvarl.shared.policies.MlpPolicy`, two hidden layers of 64), deciding every frame;
- ``action_belief`` (not in the total): the same for an ``mlp`` bundle over the robot's
  belief of the ball and the goal (:mod:`cvarl.shared.belief`).

Snapshots (``--paced-frames``): the loop paced at 30 Hz as on the robot, timed frame to
DRIVE with the operator's view's snapshots off, then on (the real
:class:`cvarl.onboard.snapshot.Snapshotter` at 2 Hz of the loop's clock: the policy's
insight and the offer on the loop, downscale + JPEG + Snapshot encoding on its thread, on
the same core), in alternating blocks of 150 frames; the ratio is on / off. The publish
is a no-op here: on the robot it is a DROP put on that same thread.

The peer is the naive pipeline of docs/DESIGN.md, "Measured pitfalls" (full-frame HSV, four inRange
masks, a 3x3 opening each, connected components) on the same frames; the ratio is
naive / ours. OpenCV runs on one thread and the process is pinned to one core.

Example:
    .venv/bin/python bench/onboard_latency.py --frames 5000 --json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import cv2
import numpy as np

from cvarl.firmware_bridge.protocol import Drive, encode_frame
from cvarl.offboard.learning.student_views import belief_model
from cvarl.onboard.blobs import BlobExtractor, BlobsConfig, hsv_mask
from cvarl.onboard.snapshot import SnapshotConfig, Snapshotter
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.belief import BELIEF_FEATURES
from cvarl.shared.bundle import Estimator, layout_state_count, make_bundle
from cvarl.shared.features import FEATURE_NAMES
from cvarl.shared.messages import ObjectFeatures, ObsAction, encode
from cvarl.shared.mlp import N_CODES, MlpSpec
from cvarl.shared.policies import MlpPolicy, TilePolicy
from cvarl.shared.policy import Policy
from cvarl.shared.tiles import TileSpec
from cvarl.sim.config import SimConfig
from cvarl.sim.world import World


def render_frames(count: int, seed: int) -> list[np.ndarray]:
    """Render ``count`` frames from random poses roughly facing the goal."""
    world = World(n_robots=2)
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(count):
        x, y = rng.uniform(-3.0, 3.2), rng.uniform(-1.8, 1.8)
        h = math.atan2(-y, 4.11 - x) + rng.uniform(-0.5, 0.5)
        d = rng.uniform(0.5, 4.0)
        ball = (x + d * math.cos(h), y + d * math.sin(h), 0.0, 0.0)
        other = (min(x + rng.uniform(1.0, 3.0), 3.5), float(np.clip(y + rng.uniform(-1, 1), -2, 2)))
        world.reset(robots=[(x, y, h), (*other, rng.uniform(-3, 3))], ball=ball)
        frames.append(world.render(0))
    return frames


def make_policy(seed: int, kind: str = "tabular") -> Policy | TilePolicy | MlpPolicy:
    """A ball + goal policy with random state maps and weights, of a bundle kind.

    ``tiles``: the trainer's default tile coding (12 tilings of width 2, 2^16 rows) over
    4 ball and 2 goal states, re-deciding every frame (hold cap 1: the costliest);
    ``mlp``: a network over the same states and the visibility codes, hidden 64 x 64;
    ``belief``: the same network over the robot's belief of the ball and the goal.
    """
    rng = np.random.default_rng(seed)
    objects = []
    for name, n in (("ball", 2 if kind == "tabular" else 4), ("goal", 2)):
        q, l = len(FEATURE_NAMES[name]), 3
        objects.append(
            Estimator(
                object=name, kind=name, m=2, q=q, l=l, n=n,
                U_n=rng.normal(size=(n, l * (2 + q))) * 0.01,
                p_mean=np.full(l * (2 + q), 100.0),
                edges=np.tile([-1.0, 1.0], (n, 1)),
            )
        )  # fmt: skip
    if kind == "tabular":
        q_table = rng.normal(size=(layout_state_count(objects), len(ACTION_TABLE)))
        bundle = make_bundle(
            version=1, robot="bench", task="shoot", objects=objects, q_table=q_table
        )
        return Policy(bundle, rng=rng)
    if kind in ("mlp", "belief"):
        features = tuple(est.q for est in objects)
        belief = belief_model(SimConfig()) if kind == "belief" else None
        n_in = BELIEF_FEATURES if belief else 4 + 2 + 2 * N_CODES + sum(features)
        spec = MlpSpec(
            (4, 2),
            features,
            rng.normal(size=n_in),
            rng.uniform(0.5, 2.0, size=n_in),
            ((rng.normal(size=(n_in, 64)), rng.normal(size=64)),
             (rng.normal(size=(64, 64)), rng.normal(size=64))),
            rng.normal(size=len(ACTION_TABLE)),
            belief=belief,
        )  # fmt: skip
        bundle = make_bundle(
            version=1,
            robot="bench",
            task="shoot",
            objects=objects,
            q_table=rng.normal(size=(64, len(ACTION_TABLE))),
            policy="mlp",
            mlp=spec,
            width_px=640,
        )
        return MlpPolicy(bundle, rng=rng)
    tiles = TileSpec.random((4, 2), n_tilings=12, widths=(2.0,), size=1 << 16, seed=seed)
    bundle = make_bundle(
        version=1,
        robot="bench",
        task="shoot",
        objects=objects,
        q_table=rng.normal(size=(tiles.size, len(ACTION_TABLE))),
        policy="tiles",
        tiles=tiles,
        width_px=640,
    )
    return TilePolicy(bundle, rng=rng)


def naive_features(frame: np.ndarray, config: BlobsConfig, kernel: np.ndarray) -> int:
    """The naive full-frame pipeline (DESIGN.md, measured pitfalls), the peer; blob count."""
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    found = 0
    for color in config.colors().values():
        mask = cv2.morphologyEx(hsv_mask(hsv, color), cv2.MORPH_OPEN, kernel)
        found += cv2.connectedComponentsWithStats(mask, connectivity=8)[0] - 1
    return found


def paced_totals(
    frames: list[np.ndarray],
    extractor: BlobExtractor,
    policy: Policy,
    kinds: dict[str, str],
    *,
    count: int,
    block: int = 150,
    fps: float = 30.0,
) -> dict[str, list[float]]:
    """Time frame -> DRIVE at ``fps``, snapshots off and on in alternating blocks.

    Returns:
        The per-frame totals in ms, under ``off`` and ``on``.
    """
    published: list[int] = []
    snapshotter = Snapshotter(SnapshotConfig(), lambda payload: published.append(len(payload)))
    totals: dict[str, list[float]] = {"off": [], "on": []}
    clock = time.perf_counter
    period_s = 1.0 / fps
    next_s = clock()
    try:
        for i in range(count):
            on = (i // block) % 2 == 1
            frame = frames[i % len(frames)]
            next_s += period_s
            time.sleep(max(0.0, next_s - clock()))
            t0 = clock()
            ys = extractor.extract(frame)
            action = policy.act(ys)
            v, phi = ACTION_TABLE[action]
            encode_frame(Drive(v, phi, 100), seq=i % 0xFFFF + 1)
            t1 = clock()
            if on and snapshotter.due(t0):
                insight = policy.insight()
                obs = ObsAction(
                    robot="bench", boot="b", seq=i, t_s=t0, action=action,
                    u=(float(v), float(phi)), mode="greedy", model_version=1,
                    state=policy.last_state,
                    objects={n: ObjectFeatures.from_array(kinds[n], y) for n, y in ys.items()},
                )  # fmt: skip
                snapshotter.offer(t0, frame, obs, insight)
            policy.push(action, ys)
            totals["on" if on else "off"].append((t1 - t0) * 1e3)
    finally:
        snapshotter.close()
    if not published and totals["on"]:
        raise RuntimeError("bench: snapshots on, but the Snapshotter published none")
    return totals


def summary(ms: list[float]) -> dict[str, float]:
    """Median and p99 of a list of milliseconds."""
    arr = np.asarray(ms)
    return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99))}


def main() -> None:
    """Run the benchmark and print the table (and the JSON line with --json)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=5000, help="frames timed (default 5000)")
    parser.add_argument("--distinct", type=int, default=200, help="distinct rendered frames")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="last line: JSON of the figures")
    parser.add_argument(
        "--paced-frames",
        type=int,
        default=1800,
        help="frames timed at 30 Hz, snapshots off and on (default 1800: 60 s)",
    )
    parser.add_argument("--quick", action="store_true", help="500 frames of 20 distinct")
    args = parser.parse_args()
    if args.quick:
        args.frames, args.distinct, args.paced_frames = 500, 20, 300
    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    frames = render_frames(args.distinct, args.seed)
    config = BlobsConfig()
    extractor = BlobExtractor(config, width_px=640, height_px=480)
    policy = make_policy(args.seed)
    tile_policy = make_policy(args.seed, "tiles")
    mlp_policy = make_policy(args.seed, "mlp")
    belief_policy = make_policy(args.seed, "belief")
    kinds = {name: c.kind for name, c in config.colors().items()}
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
    stages: dict[str, list[float]] = {
        "features": [],
        "action": [],
        "drive": [],
        "record": [],
        "action_tiles": [],
        "action_mlp": [],
        "action_belief": [],
    }
    totals, naive = [], []
    clock = time.perf_counter
    for i in range(args.frames):
        frame = frames[i % len(frames)]
        t0 = clock()
        ys = extractor.extract(frame)
        t1 = clock()
        action = policy.act(ys)
        policy.push(action, ys)
        t2 = clock()
        v, phi = ACTION_TABLE[action]
        encode_frame(Drive(v, phi, 100), seq=i % 0xFFFF + 1)
        t3 = clock()
        obs = ObsAction(
            robot="bench", boot="b", seq=i, t_s=i / 30, action=action, u=(float(v), float(phi)),
            mode="greedy", model_version=1, state=policy.last_state,
            objects={n: ObjectFeatures.from_array(kinds[n], y) for n, y in ys.items()},
        )  # fmt: skip
        encode(obs)
        t4 = clock()
        for name, a, b in (("features", t0, t1), ("action", t1, t2), ("drive", t2, t3)):
            stages[name].append((b - a) * 1e3)
        stages["record"].append((t4 - t3) * 1e3)
        t5 = clock()
        tile_policy.push(tile_policy.act(ys), ys)
        stages["action_tiles"].append((clock() - t5) * 1e3)
        t6 = clock()
        mlp_policy.push(mlp_policy.act(ys), ys)
        stages["action_mlp"].append((clock() - t6) * 1e3)
        t7 = clock()
        belief_policy.push(belief_policy.act(ys), ys)
        stages["action_belief"].append((clock() - t7) * 1e3)
        totals.append((t3 - t0) * 1e3)
        if i % 5 == 0:
            n0 = clock()
            naive_features(frame, config, kernel)
            naive.append((clock() - n0) * 1e3)
    paced = paced_totals(frames, extractor, policy, kinds, count=args.paced_frames)
    snap_off, snap_on = summary(paced["off"]), summary(paced["on"])
    figures = {
        "snapshots_off_ms": snap_off,
        "snapshots_on_ms": snap_on,
        "snapshots_median_ratio": snap_on["median"] / snap_off["median"],
        "total_ms_median": summary(totals)["median"],
        "total_ms_p99": summary(totals)["p99"],
        "stages": {name: summary(ms) for name, ms in stages.items()},
        "naive_features": summary(naive),
        "features_speedup_vs_naive": summary(naive)["median"]
        / summary(stages["features"])["median"],
        "frames": args.frames,
    }
    print(f"onboard latency over {args.frames} frames (640x480 BGR, 1 core), ms")
    print(f"{'stage':<22}{'median':>10}{'p99':>10}")
    for name, s in figures["stages"].items():
        print(f"{name:<22}{s['median']:>10.3f}{s['p99']:>10.3f}")
    total = (figures["total_ms_median"], figures["total_ms_p99"])
    print(f"{'total (frame->DRIVE)':<22}{total[0]:>10.3f}{total[1]:>10.3f}")
    n = figures["naive_features"]
    print(f"{'naive features (peer)':<22}{n['median']:>10.3f}{n['p99']:>10.3f}")
    print(f"features speed-up vs naive: {figures['features_speedup_vs_naive']:.2f}x (median)")
    print(
        "(action: a tabular bundle; action_tiles, action_mlp and action_belief, not in the "
        "total: a tiles bundle, an mlp bundle, and an mlp bundle over the belief)"
    )
    print(
        f"paced at 30 Hz, frame->DRIVE: snapshots off {snap_off['median']:.3f} / "
        f"{snap_off['p99']:.3f}, on (2 Hz) {snap_on['median']:.3f} / {snap_on['p99']:.3f} "
        f"(median, p99 ms; median ratio on/off {figures['snapshots_median_ratio']:.3f})"
    )
    print("goal: total median <= 3 ms, p99 <= 8 ms; a decision (action) p99 <= 2 ms")
    if args.json:
        print(json.dumps(figures))


if __name__ == "__main__":
    main()
