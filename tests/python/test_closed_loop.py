"""The controller inside scipy's solve_ivp: an independent integrator of the closed loop."""

import numpy as np
import pytest

scipy_integrate = pytest.importorskip("scipy.integrate")


def test_solve_ivp_ends_where_the_rollout_ends(corridor):
    # The corridor's agents follow ż = u; solve_ivp (RK45, rtol 1e-9) of ż = u(t, z) with the
    # controller against the library's RK4 closed loop on n_t = 400 steps.
    ctl = corridor.controller()
    _, xs, _ = corridor.rollout(nt=400)
    x0 = xs[0].astype(np.float64)
    sol = scipy_integrate.solve_ivp(
        lambda t, z: ctl.control(t, z), (0.0, 1.0), x0, rtol=1e-9, atol=1e-9
    )
    assert sol.success, sol.message
    np.testing.assert_allclose(sol.y[:, -1], xs[-1], rtol=0, atol=1e-4)
