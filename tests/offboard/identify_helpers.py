"""Data built by hand for the identification tests: records that are singular somewhere."""

from __future__ import annotations

import numpy as np


def inputs_held_through_every_long_window(rng: np.random.Generator):
    """Return (u, y) of an object seen in runs, out of view for a row between them.

    Runs of 12 rows keep one action; runs of 3 rows change it every row. Only the long
    runs hold windows of l = 2 (4 rows), and in each of them the past input equals the
    future inputs: the windows of l = 2 are singular, those of l = 1 are not.
    """
    u_rows, y_rows, y = [], [], np.zeros(2)
    for run in range(120):
        n = 12 if run % 2 == 0 else 3
        held = np.full(n, rng.choice([-1.0, 1.0]))
        for action in held if n == 12 else rng.choice([-1.0, 1.0], n):
            y = np.array([[0.8, 0.1], [0.0, 0.5]]) @ y + np.array([1.0, 0.5]) * action
            y = y + 0.1 * rng.standard_normal(2)
            u_rows.append([action])
            y_rows.append(y)
        u_rows.append([0.0])
        y_rows.append(np.full(2, np.nan))  # out of view between runs
    return np.array(u_rows), np.array(y_rows)


def input_varying_in_the_first_fifth_only(rng: np.random.Generator, n_rows: int = 1500):
    """Return (u, y, episode): u1 is held at 0 after the first fifth of the rows.

    u0 is a random action in {-1, 0, 1} held 5 rows at a time throughout; u1 is one in
    {-1, 1} held 5 rows at a time in rows 0 .. n_rows/5 - 1 and 0 after. Over all rows
    every input varies, but held-out scoring's fold that holds out the first fifth fits
    on rows where u1 never changes: that fold alone is singular. Ten episodes of equal
    length; y is a noisy second-order response to both inputs.
    """
    fifth = n_rows // 5
    u = np.zeros((n_rows, 2))
    u[:, 0] = np.repeat(rng.choice([-1.0, 0.0, 1.0], n_rows // 5 + 1), 5)[:n_rows]
    u[:fifth, 1] = np.repeat(rng.choice([-1.0, 1.0], fifth // 5 + 1), 5)[:fifth]
    A = np.array([[0.8, 0.2], [-0.1, 0.7]])
    B = np.array([[1.0, 0.3], [0.2, 1.0]])
    x, y = np.zeros(2), np.empty((n_rows, 2))
    for t in range(n_rows):
        x = A @ x + B @ u[t]
        y[t] = x + 0.05 * rng.standard_normal(2)
    return u, y, np.repeat(np.arange(10), n_rows // 10)
