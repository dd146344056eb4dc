"""The kernels' environment settings from Python: a bad NEURAL_OC_ISA fails the import with the
package's InvalidInputError, naming the variable, the value and the allowed values; a good one
(the baseline routes) gives the best routes' controls to f32 rounding."""

import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import CORRIDOR


def run_python(code: str, isa: str, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, NEURAL_OC_ISA=isa)
    return subprocess.run(
        [sys.executable, "-c", code, *args], env=env, capture_output=True, text=True
    )


def test_a_bad_isa_ceiling_fails_the_import_naming_the_allowed_values():
    done = run_python("import neural_oc", "sse4")
    assert done.returncode != 0
    for part in ("InvalidInputError", "NEURAL_OC_ISA", "sse4", "avx512", "avx2", "baseline"):
        assert part in done.stderr, done.stderr


def cpu_has_avx2() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return any(l.startswith("flags") and " avx2" in l for l in f)
    except OSError:
        return False


def test_the_baseline_routes_give_the_best_routes_controls(tmp_path):
    if not cpu_has_avx2():
        # Without AVX2 both runs would take the baseline routes: one route against itself.
        pytest.skip("no AVX2 on this CPU (or no /proc/cpuinfo): the baseline routes are the only ones")
    code = (
        "import sys, neural_oc, numpy as np\n"
        "ctl = neural_oc.Run(sys.argv[1]).controller()\n"
        "X = np.random.default_rng(3).normal(size=(64, 4)).astype(np.float32)\n"
        "np.save(sys.argv[2], ctl.control(0.4, X))\n"
    )
    u = {}
    for isa in ("avx512", "baseline"):
        out = tmp_path / f"{isa}.npy"
        done = run_python(code, isa, str(CORRIDOR), str(out))
        assert done.returncode == 0, done.stderr
        u[isa] = np.load(out)
    # f32 rounding of controls up to ~50 in size: an entry near 0 (a difference of large
    # terms) differs by that size's rounding, not its own.
    scale = np.abs(u["avx512"]).max()
    np.testing.assert_allclose(u["baseline"], u["avx512"], rtol=1e-5, atol=1e-5 * scale)
