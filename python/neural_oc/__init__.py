"""neural-oc from Python: train a neural value function Φ for an optimal control problem
(Onken et al., ECC 2021), evaluate it, and use its feedback law with numpy arrays.

The work is done by the compiled library (the same code as the ``neural-oc`` command line);
this package converts types and releases the GIL around training and batched calls.

>>> import neural_oc
>>> run = neural_oc.train("configs/corridor.toml", out="runs/corridor", iters=100)
>>> run.eval()["l_plus_G"]                                  # doctest: +SKIP
>>> ctl = run.controller()
>>> ctl.control(0.0, [-2.0, -2.0, 2.0, -2.0])               # doctest: +SKIP
>>> run.eval_states(np.random.randn(100, 4))["l_plus_G"]    # doctest: +SKIP
>>> run.plot("corridor.svg")                                # doctest: +SKIP
"""

from ._neural_oc import (
    CheckpointError,
    ConfigError,
    Controller,
    DeviceError,
    DimensionError,
    DivergedError,
    Error,
    InvalidInputError,
    IoError,
    LockedError,
    NonFiniteResultError,
    Run,
    TooLargeError,
    import_weights,
    scenarios,
    train,
)

__all__ = [
    "CheckpointError",
    "ConfigError",
    "Controller",
    "DeviceError",
    "DimensionError",
    "DivergedError",
    "Error",
    "InvalidInputError",
    "IoError",
    "LockedError",
    "NonFiniteResultError",
    "Run",
    "TooLargeError",
    "import_weights",
    "scenarios",
    "train",
]
