"""Shared helpers of the Python tests (run by .ci/run after `pip install .`).

Tests that need the reference weights (`../shared/reference/neuraloc-pretrained/`) or the
`neural-oc` binary skip, saying where they looked, when these are absent, as in a fresh clone;
under CI=true their absence fails them, as in the Rust tests.
"""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT.parent / "shared" / "reference" / "neuraloc-pretrained"
CORRIDOR = ROOT / "checkpoints" / "corridor"

# tests/common/mod.rs's small_config_toml: the corridor at width 8, 64 samples, 4 RK4 steps,
# a row in metrics.jsonl every iteration, validation every 3, checkpoints every 2, no certify
# phase.
SMALL = {
    "problem": {
        "name": "corridor",
        "alpha": [100.0, 10000.0, 300.0],
        "beta": [0.02, 0.02, 0.02],
    },
    "model": {"width": 8, "depth": 2},
    "train": {
        "iters": 6,
        "n_train": 64,
        "nt": 4,
        "nt_val": 4,
        "lr": 0.01,
        "lr_decay": 0.1,
        "lr_freq": 12,
        "reset_to_best": True,
        "sample_freq": 4,
        "val_freq": 3,
        "log_freq": 1,
        "checkpoint_freq": 2,
        "weight_decay": 0.0,
        "seed": 11,
        "certify": False,
    },
}

SMALL_TOML = """\
[problem]
name = "corridor"
alpha = [100.0, 10000.0, 300.0]
beta = [0.02, 0.02, 0.02]

[model]
width = 8
depth = 2

[train]
iters = 6
n_train = 64
nt = 4
nt_val = 4
lr = 0.01
lr_decay = 0.1
lr_freq = 12
reset_to_best = true
sample_freq = 4
val_freq = 3
log_freq = 1
checkpoint_freq = 2
weight_decay = 0.0
seed = 11
certify = false
"""


def ci() -> bool:
    return os.environ.get("CI") == "true"


def missing(what: str) -> None:
    """Skips the test for want of `what`, or fails it under CI=true."""
    if ci():
        pytest.fail(f"CI=true but {what}; the check cannot be skipped")
    pytest.skip(f"skipped: {what}")


def reference_file(name: str) -> Path:
    path = REFERENCE / name
    if not path.is_file():
        missing(f"the reference file is absent (looked for {path})")
    return path


def cli_binary() -> Path:
    """The `neural-oc` binary of this checkout's release build (NEURAL_OC_BIN overrides)."""
    given = os.environ.get("NEURAL_OC_BIN")
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    for path in [Path(given)] if given else [target / "release" / "neural-oc"]:
        if path.is_file():
            return path
    found = shutil.which("neural-oc")
    if found:
        return Path(found)
    missing(f"the neural-oc binary is absent (looked in {target / 'release'}, set NEURAL_OC_BIN)")
    raise AssertionError("unreachable")


def cli(*args: str) -> subprocess.CompletedProcess:
    """Runs the binary, which must succeed."""
    done = subprocess.run(
        [str(cli_binary()), *args], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr
    return done


def without_time(rows):
    """Metrics rows without their wall-clock field."""
    return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in rows]


@pytest.fixture
def small_toml(tmp_path) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(SMALL_TOML)
    return path


@pytest.fixture(scope="session")
def corridor():
    """The shipped corridor run."""
    import neural_oc

    return neural_oc.Run(CORRIDOR)


def safetensors_tensors(path: Path) -> dict:
    """The tensors of a safetensors file as {name: (dtype, shape, raw bytes)} (their order in
    the file is not fixed)."""
    import json
    import struct

    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    data = raw[8 + n :]
    return {
        k: (v["dtype"], tuple(v["shape"]), data[v["data_offsets"][0] : v["data_offsets"][1]])
        for k, v in header.items()
        if k != "__metadata__"
    }
