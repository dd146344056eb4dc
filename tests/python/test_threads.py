"""One Controller shared by several Python threads gives the numbers of one thread."""

from concurrent.futures import ThreadPoolExecutor

import numpy as np


def test_threads_share_a_controller(corridor):
    ctl = corridor.controller()
    rng = np.random.default_rng(11)
    states = [rng.normal(size=(200, 4)).astype(np.float32) for _ in range(8)]

    def work(X):
        one = np.stack([ctl.control(0.3, x) for x in X])
        many = ctl.control(0.3, X)
        grads = ctl.gradient(0.7, X)
        return one, many, grads

    serial = [work(X) for X in states]
    with ThreadPoolExecutor(max_workers=4) as pool:
        threaded = list(pool.map(work, states))
    for a, b in zip(serial, threaded):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
