"""The hand-coded passer over N envs at once: :class:`~cvarl.sim.behaviors.Passer`, batched.

It remembers (its previous action and pose, its stage, the receiver's last pose), so it
sees every step of every env and is told the actions applied; it picks exactly the scalar
passer's action (``tests/sim/test_batch_behaviors.py``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cvarl.shared.actions import ACTION_TABLE
from cvarl.sim import behaviors as bh
from cvarl.sim.batch_kinematics import Rolling, hypot, nonzero, roll_time, select
from cvarl.sim.batch_truth import BatchController, BatchTruth
from cvarl.sim.behaviors import (
    BACKWARD,
    BACKWARD_LEFT,
    BACKWARD_RIGHT,
    FORWARD,
    STOP,
    Passer,
    steer_to,
)

__all__ = ["BatchPasser"]

#: Drive velocity v of each action index.
_DRIVE = np.array([v for v, _ in ACTION_TABLE], dtype=np.int64)
#: The passer's turns of a kicking line near a wall, in the order it tries them.
_TURNS_RAD = np.array([sign * k * 0.13 for k in range(1, 13) for sign in (1.0, -1.0)])


class _Motion(NamedTuple):
    """The receivers' estimated motion this step, for :meth:`BatchPasser._predict`.

    Attributes:
        x: Where each receiver is now, m, shape (k,).
        y: The same, y.
        vx: Its estimated velocity, m/s, shape (k,).
        vy: The same, y.
        speed: |v|, m/s.
        ux: The unit vector of v (where moving).
        uy: The same, y.
        behind: How far it can go back along -u before it turns back, m.
        span: The length of its to-and-fro path, m.
        folds: Where its path folds back at the walls (else it goes straight on).
    """

    x: NDArray[np.float64]
    y: NDArray[np.float64]
    vx: NDArray[np.float64]
    vy: NDArray[np.float64]
    speed: NDArray[np.float64]
    ux: NDArray[np.float64]
    uy: NDArray[np.float64]
    behind: NDArray[np.float64]
    span: NDArray[np.float64]
    folds: NDArray[np.bool_]


class BatchPasser(BatchController):
    """:class:`~cvarl.sim.behaviors.Passer` for N envs, with each env's memory as arrays.

    The memory is the scalar passer's: the receiver's last ``velocity_window_steps`` + 1
    positions and its velocity, the last pose and action, the recovery count and action,
    and whether it is backing off or pushing. Tell it the applied actions with
    :meth:`executed`. The receiver's room to turn back in (a bisection each) is found once
    per step instead of once per prediction: it does not depend on the time ahead.

    Args:
        passer: The scalar controller whose settings it uses.
        n_envs: N.
    """

    remembers = True

    def __init__(self, passer: Passer, n_envs: int) -> None:
        super().__init__(n_envs)
        self.speed_mps = passer.speed_mps
        self.decel_mps2 = passer.decel_mps2
        self.contact_m = passer.contact_m
        self.control_hz = passer.control_hz
        self.field = passer.field
        self.receiver_velocity = passer.receiver_velocity
        self.lead_cap_s = passer.lead_cap_s
        self.velocity_window_steps = passer.velocity_window_steps
        self.turn_margin_m = passer.turn_margin_m
        n, w = n_envs, passer.velocity_window_steps + 1
        self._others = np.zeros((n, w, 2))  # the receiver's positions, the newest last
        self._seen = np.zeros(n, dtype=np.int64)  # how many of them there are
        self._other_v = np.zeros((n, 2))
        self._prev_pose = np.full((n, 3), np.nan)  # NaN: none yet, so it "moved"
        self._prev_action = np.full(n, STOP, dtype=np.int64)
        self._recover = np.zeros(n, dtype=np.int64)
        self._recover_action = np.full(n, STOP, dtype=np.int64)
        self._backing = np.zeros(n, dtype=np.bool_)
        self._pushing = np.zeros(n, dtype=np.bool_)

    def reset(self, index: ArrayLike, seeds: ArrayLike) -> None:
        """Forget the envs' last episodes (the passer is deterministic; seeds are unused)."""
        self._seen[index] = 0
        self._other_v[index] = 0.0
        self._prev_pose[index] = np.nan
        self._prev_action[index] = STOP
        self._recover[index] = 0
        self._recover_action[index] = STOP
        self._backing[index] = False
        self._pushing[index] = False

    def act(self, truth: BatchTruth, index: ArrayLike | None = None) -> NDArray[np.int64]:
        """Return the asked envs' next actions; ``truth.touched`` as the scalar's ``touched``.

        Ask every env at every control step (the receiver's velocity and the stuck test
        compare with the previous call); when another controller drives, tell it the
        applied actions with :meth:`executed`.
        """
        rows = self._rows(truth, index)
        if truth.other is None:
            actions = np.full(len(rows), STOP, dtype=np.int64)
        else:
            with np.errstate(invalid="ignore", divide="ignore"):
                actions = self._act(truth, rows)
        self._prev_action[rows] = actions
        return actions

    def executed(self, actions: ArrayLike, index: ArrayLike | None = None) -> None:
        """Record the actions actually applied after the last :meth:`act` call."""
        self._prev_action[self._rows(None, index)] = actions

    def _act(self, truth: BatchTruth, rows: NDArray[np.int64]) -> NDArray[np.int64]:
        pose, ball, other = truth.pose, truth.ball, truth.other
        assert other is not None
        motion = self._track(other, rows)
        moved = (pose != self._prev_pose[rows]).any(axis=1)
        self._prev_pose[rows] = pose
        v_prev = _DRIVE[self._prev_action[rows]]
        recover, recover_action = self._recover[rows], self._recover_action[rows]
        stuck = ~moved & (v_prev != 0) & (recover == 0)
        recover = np.where(stuck, bh._STUCK_STEPS, recover)
        recover_action = np.where(stuck, np.where(v_prev > 0, BACKWARD, FORWARD), recover_action)
        recovering = recover > 0
        self._recover[rows] = np.where(recovering, recover - 1, recover)
        self._recover_action[rows] = recover_action
        touched = True if truth.touched is None else truth.touched
        hit = ~recovering & touched & self._will_hit(ball, motion)
        approach, pushing, backing = self._approach(
            pose, ball, motion, self._pushing[rows], self._backing[rows]
        )
        approaching = ~recovering & ~hit
        self._pushing[rows] = np.where(approaching, pushing, self._pushing[rows])
        self._backing[rows] = np.where(approaching, backing, self._backing[rows])
        action = np.where(recovering, recover_action, np.where(hit, STOP, approach))
        return self._safe(action, pose, other)

    def _track(self, other: NDArray[np.float64], rows: NDArray[np.int64]) -> _Motion:
        """Add the receivers' positions to their windows; return their estimated motion."""
        window = self._others[rows]
        window[:, :-1] = window[:, 1:]
        window[:, -1] = other[:, :2]
        seen = np.minimum(self._seen[rows] + 1, window.shape[1])
        self._others[rows], self._seen[rows] = window, seen
        first = window[np.arange(len(rows)), window.shape[1] - seen]
        v = self._other_v[rows]
        if self.receiver_velocity:
            rate = self.control_hz / np.maximum(seen - 1, 1)
            v = np.where((seen > 1)[:, None], (other[:, :2] - first) * rate[:, None], v)
            self._other_v[rows] = v
        ox, oy = other[:, 0], other[:, 1]
        vx, vy = v.T
        speed = hypot(vx, vy)
        ux, uy = vx / speed, vy / speed
        if self.turn_margin_m is None:
            zero = np.zeros_like(speed)
            return _Motion(ox, oy, vx, vy, speed, ux, uy, zero, zero, zero > 0)
        behind = self._room(ox, oy, -ux, -uy)
        span = self._room(ox, oy, ux, uy) + behind
        return _Motion(ox, oy, vx, vy, speed, ux, uy, behind, span, speed >= 1e-6)

    def _room(
        self, x: NDArray[np.float64], y: NDArray[np.float64], ux: NDArray, uy: NDArray
    ) -> NDArray[np.float64]:
        """Return how far each receiver can go along (ux, uy) before it turns back."""
        assert self.field is not None and self.turn_margin_m is not None
        inside, margin = self.field.inside, self.turn_margin_m
        lo = np.zeros_like(x)
        hi = np.full_like(x, 2.0 * (self.field.half_length_m + self.field.half_width_m))
        for _ in range(bh._ROOM_STEPS):
            mid = 0.5 * (lo + hi)
            ahead = inside(x + mid * ux, y + mid * uy, margin)
            lo, hi = np.where(ahead, mid, lo), np.where(ahead, hi, mid)
        return np.where(inside(x, y, margin), lo, 0.0)

    def _predict(
        self, m: _Motion, t_s: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return where each receiver will be after ``t_s`` at its estimated velocity."""
        x, y = m.x + m.vx * t_s, m.y + m.vy * t_s
        if not m.folds.any():
            return x, y
        along = np.remainder(m.behind + m.speed * t_s, 2.0 * m.span)
        offset = np.where(along <= m.span, along, 2.0 * m.span - along) - m.behind
        short = m.span < 1e-6
        return (
            np.where(m.folds, np.where(short, m.x, m.x + offset * m.ux), x),
            np.where(m.folds, np.where(short, m.y, m.y + offset * m.uy), y),
        )

    def _lead(
        self, bx: NDArray[np.float64], by: NDArray[np.float64], m: _Motion
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return where each receiver will be when a ball kicked from (bx, by) reaches it."""
        tx, ty = m.x, m.y
        for _ in range(bh._INTERCEPT_STEPS):
            d = hypot(tx - bx, ty - by)
            tau = np.minimum(roll_time(bh._KICK_MPS, d, self.decel_mps2), self.lead_cap_s)
            tx, ty = self._predict(m, tau)
        return tx, ty

    def _will_hit(self, ball: NDArray[np.float64], m: _Motion) -> NDArray[np.bool_]:
        """Return where each rolling ball will run into its receiver (moving on)."""
        bx, by, vx, vy = ball.T
        speed = hypot(vx, vy)
        dx, dy = vx / speed, vy / speed
        reach = speed * speed / (2.0 * self.decel_mps2)
        along = (m.x - bx) * dx + (m.y - by) * dy
        t_s = np.minimum(
            roll_time(speed, np.minimum(along, reach), self.decel_mps2), self.lead_cap_s
        )
        ox, oy = self._predict(m, t_s)
        ahead = (ox - bx) * dx + (oy - by) * dy - 0.25
        perp = abs(-(ox - bx) * dy + (oy - by) * dx)
        return (speed >= 0.1) & (along > 0) & (perp < bh._HIT_M) & (ahead > 0) & (ahead < reach)

    def _feasible(
        self, bx: NDArray, by: NDArray, ex: NDArray, ey: NDArray
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Turn each kicking line until the spot behind the ball lies inside the field."""
        f = self.field
        if f is None:
            return ex, ey
        d = self.contact_m + 0.1
        turn = ~f.inside(bx - d * ex, by - d * ey, bh._STAGE_WALL_M)
        if not turn.any():
            return ex, ey
        a = np.arctan2(ey[turn], ex[turn])[:, None] + _TURNS_RAD
        cx, cy = np.cos(a), np.sin(a)
        tx, ty = bx[turn, None], by[turn, None]
        fits = f.inside(tx - d * cx, ty - d * cy, bh._STAGE_WALL_M) & f.inside(
            tx + 0.3 * cx, ty + 0.3 * cy, 0.1
        )
        first, found = fits.argmax(axis=1), fits.any(axis=1)
        picked = np.arange(len(first))
        ex, ey = ex.copy(), ey.copy()
        ex[turn] = np.where(found, cx[picked, first], ex[turn])
        ey[turn] = np.where(found, cy[picked, first], ey[turn])
        return ex, ey

    def _approach(
        self,
        pose: NDArray[np.float64],
        ball: NDArray[np.float64],
        m: _Motion,
        pushing: NDArray[np.bool_],
        backing: NDArray[np.bool_],
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_]]:
        """Return the approach's actions and the new pushing and backing flags."""
        rx, ry, h = pose.T
        ball_x, ball_y, ball_vx, ball_vy = ball.T
        d_ball = hypot(ball_x - rx, ball_y - ry)
        bx, by = Rolling(ball, self.decel_mps2).at(d_ball / self.speed_mps)
        tx, ty = self._lead(bx, by, m)
        dist = nonzero(hypot(tx - bx, ty - by))
        ex, ey = self._feasible(bx, by, (tx - bx) / dist, (ty - by) / dist)
        wx, wy = rx - bx, ry - by
        behind = -(wx * ex + wy * ey)  # > 0: the robot is on the far side from the target
        lateral = wx * -ey + wy * ex
        heading_err = bh._wrap(np.arctan2(ey, ex) - h)
        c = self.contact_m
        lined = (abs(heading_err) < bh._ALIGN_RAD) & (abs(lateral) < bh._PASS_ALIGN_M)
        lined &= behind > 0.6 * c
        lined |= (
            pushing
            & (abs(heading_err) < bh._KEEP_RAD)
            & (abs(lateral) < bh._KEEP_M)
            & (behind > 0.5 * c)
        )
        bearing_ball = bh._wrap(np.arctan2(ball_y - ry, ball_x - rx) - h)
        away = ((ball_x - rx) * ball_vx + (ball_y - ry) * ball_vy) / nonzero(d_ball)
        ahead = abs(bearing_ball) < math.pi / 2
        backing = backing | (~lined & ahead & (away < bh._AWAY_MPS) & (d_ball < c + bh._BACKOFF_M))
        room = d_ball - c - 0.1
        # Room for an S-bend of the minimum turning radius (about 0.3 m) onto the line.
        done = (abs(heading_err) < 0.7 * bh._ALIGN_RAD) & (room > 2.0 * np.sqrt(0.3 * abs(lateral)))
        backing &= ~(lined | ~ahead | (d_ball > c + bh._BACKOFF_MAX_M) | done)
        carrot = np.maximum(behind - bh._LOOKAHEAD_M, c + 1.5 * abs(lateral))
        action = select(
            [backing, behind < 0.6 * c, lined],
            [
                np.where(heading_err > 0, BACKWARD_RIGHT, BACKWARD_LEFT),
                bh._go_round(pose.T, bx, by, ex, ey, lateral, c),
                steer_to(pose.T, bx + dist * ex, by + dist * ey, tolerance_rad=bh._AIM_RAD),
            ],
            steer_to(pose.T, bx - carrot * ex, by - carrot * ey, tolerance_rad=0.05),
        )
        return action, lined, backing

    def _safe(
        self, action: NDArray[np.int64], pose: NDArray[np.float64], other: NDArray[np.float64]
    ) -> NDArray[np.int64]:
        """Return ``action``, or stop where it would drive at the nearby receiver."""
        v = _DRIVE[action]
        dx, dy = other[:, 0] - pose[:, 0], other[:, 1] - pose[:, 1]
        near = (v != 0) & ~(dx * dx + dy * dy > bh._CLEAR_M * bh._CLEAR_M)
        bearing = abs(bh._wrap(np.arctan2(dy, dx) - pose[:, 2]))
        at = ((v > 0) & (bearing < 1.2)) | ((v < 0) & (bearing > math.pi - 1.2))
        return np.where(near & at, STOP, action)
