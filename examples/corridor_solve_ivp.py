"""The shipped corridor controller inside a scipy.integrate.solve_ivp closed loop.

    python examples/corridor_solve_ivp.py

The corridor's two agents follow ż = u; the controller gives u(t, z) = −∇ₓΦ(z, t). scipy's
adaptive RK45 integrates the closed loop, and its end point is compared with the library's
RK4 rollout on 400 steps.
"""

from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

import neural_oc

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    run = neural_oc.Run(ROOT / "checkpoints" / "corridor")
    ctl = run.controller()
    _, xs, _ = run.rollout(nt=400)  # from the problem's x₀
    x0 = xs[0]
    sol = solve_ivp(lambda t, z: ctl.control(t, z), (0.0, 1.0), x0, rtol=1e-9, atol=1e-9)
    print("solve_ivp end:", np.round(sol.y[:, -1], 5), f"({sol.nfev} evaluations)")
    print("rollout end:  ", np.round(xs[-1], 5))
    print("max difference:", float(np.abs(sol.y[:, -1] - xs[-1]).max()))


if __name__ == "__main__":
    main()
