"""Speed of the Python binding (issue 25): a benchmark, not a test.

    python scripts/python_bench.py [--bin target/release/neural-oc] [--iters 40] [--rounds 3]

1. one `Controller.control(t, x)` of the shipped corridor from Python, the call included
   (target <= 5 us), for float64 and float32 x of shape (4,);
2. one call on a batch of 10,000 corridor states (target <= 5 ms for `control`; `gradient`,
   `value` and `step` beside it);
3. `neural_oc.train` against `neural-oc train` on the corridor config: seconds per iteration
   from each run's last metrics row of the schedule (`elapsed_s / iteration`), the two alternated `--rounds`
   times (target: Python within 3 % of the CLI).

Prints medians. Figures belong in docs/performance.md, with the machine's load.
"""

import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import neural_oc

ROOT = Path(__file__).resolve().parents[1]


def per_call(f, number: int, repeat: int = 7) -> float:
    """The median over `repeat` rounds of the seconds per call of `f()`."""
    rounds = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            f()
        rounds.append((time.perf_counter() - start) / number)
    return statistics.median(rounds)


def seconds_per_iteration(run_dir: Path, iters: int) -> float:
    """Seconds per iteration of the schedule: its last logged row up to `iters` (the certify
    phase after it logs rows of its own, without `elapsed_s`, and may train further rounds)."""
    rows = [json.loads(l) for l in (run_dir / "metrics.jsonl").read_text().splitlines() if l]
    last = [r for r in rows if "elapsed_s" in r and r["iteration"] <= iters][-1]
    return last["elapsed_s"] / last["iteration"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    p.add_argument("--bin", default=str(target / "release" / "neural-oc"))
    p.add_argument("--iters", type=int, default=40)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--skip-train", action="store_true")
    args = p.parse_args()

    run = neural_oc.Run(ROOT / "checkpoints" / "corridor")
    ctl = run.controller()
    for dtype in [np.float64, np.float32]:
        x = np.array([-2.0, -2.0, 2.0, -2.0], dtype=dtype)
        s = per_call(lambda: ctl.control(0.3, x), 100_000)
        print(f"control(t, x), x {np.dtype(dtype).name} (4,): {s * 1e6:.2f} us per call (median of 7)")
    X = np.random.default_rng(0).normal(size=(10_000, 4)) * 2
    for dtype in [np.float64, np.float32]:
        Xd = X.astype(dtype)
        s = per_call(lambda: ctl.control(0.3, Xd), 20)
        print(f"control(t, X), X {np.dtype(dtype).name} (10000, 4): {s * 1e3:.2f} ms per call (median of 7)")
    Xf = X.astype(np.float32)
    for name, f in [
        ("gradient(t, X)", lambda: ctl.gradient(0.3, Xf)),
        ("value(t, X)", lambda: ctl.value(0.3, Xf)),
        ("step(t, X, dt)", lambda: ctl.step(0.3, Xf, 0.02)),
    ]:
        s = per_call(f, 10)
        print(f"{name}, X float32 (10000, 4): {s * 1e3:.2f} ms per call (median of 7)")

    if args.skip_train:
        return
    config = ROOT / "configs" / "corridor.toml"
    py, cli = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            out = Path(tmp) / f"py{k}"
            neural_oc.train(config, out=out, iters=args.iters, progress=False)
            py.append(seconds_per_iteration(out, args.iters))
            out = Path(tmp) / f"cli{k}"
            subprocess.run(
                [args.bin, "train", "--config", str(config), "--iters", str(args.iters), "--out", str(out), "--quiet"],
                check=True,
                stdout=subprocess.DEVNULL,
            )
            cli.append(seconds_per_iteration(out, args.iters))
    a, b = statistics.median(py), statistics.median(cli)
    print(f"train, corridor, {args.iters} iterations x {args.rounds} rounds: Python {a * 1e3:.1f} ms, "
          f"CLI {b * 1e3:.1f} ms per iteration (medians); Python/CLI = {a / b:.3f}")
    print("  rounds (ms): Python", [round(v * 1e3, 1) for v in py], "CLI", [round(v * 1e3, 1) for v in cli])


if __name__ == "__main__":
    main()
