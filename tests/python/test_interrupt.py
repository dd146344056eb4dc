"""Ctrl-C during train (SIGINT to a child Python process): a checkpoint is committed and
KeyboardInterrupt raised; the run then resumes."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import neural_oc
from conftest import SMALL

CHILD = r"""
import json, signal, sys
import neural_oc
# SIGINT as an interactive Python has it, whatever this process inherited: a shell that starts
# a job in the background without job control ignores SIGINT in it, and Python then installs no
# handler (the test's SIGINT would be lost and the training run on).
signal.signal(signal.SIGINT, signal.default_int_handler)
config = json.loads(sys.argv[1])
def started(row):
    if row["iteration"] == 2:
        print("started", flush=True)
try:
    neural_oc.train(config, out=sys.argv[2], callback=started, progress=False)
    print("finished", flush=True)
except KeyboardInterrupt as e:
    print("interrupted:", e, flush=True)
"""


def test_sigint_commits_a_checkpoint_and_raises_keyboard_interrupt(tmp_path: Path):
    config = json.loads(json.dumps(SMALL))
    config["train"]["iters"] = 100000
    config["train"]["checkpoint_freq"] = 100000
    out = tmp_path / "run"
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, json.dumps(config), str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    # the training's log lines come first on stdout
    for line in child.stdout:
        if line.strip() == "started":
            break
    else:
        raise AssertionError(f"the child ended before its second iteration: {child.stderr.read()}")
    child.send_signal(signal.SIGINT)
    stdout, stderr = child.communicate(timeout=120)
    assert child.returncode == 0, stderr
    last = stdout.strip().splitlines()[-1]
    assert last.startswith("interrupted:"), (stdout, stderr)
    state = json.loads((out / "state.json").read_text())
    assert f"iteration {state['iteration']}" in last
    assert state["iteration"] >= 2
    run = neural_oc.Run(out)
    resumed = run.resume(iters=state["iteration"] + 2, progress=False)
    assert resumed.metrics()[-1]["iteration"] == state["iteration"] + 2
