"""Pose a scenario as a dict, train it, evaluate it and plot its paths with matplotlib.

    python examples/train_dict_scenario.py [--iters N] [--out runs/py-swap2] [--png swap2.png]

Two agents swap places (the shipped `swap2` scenario) with a small network; the 300
iterations took 7 s on a 2-vCPU Xeon (README "From Python").
"""

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import neural_oc

CONFIG = {
    "problem": {"name": "swap2"},
    "model": {"width": 16, "depth": 2},
    "train": {
        "iters": 300,
        "n_train": 256,
        "nt": 10,
        "nt_val": 16,
        "lr": 0.01,
        "lr_freq": 200,
        "sample_freq": 25,
        "val_freq": 25,
        "log_freq": 25,
        "checkpoint_freq": 100,
        "seed": 0,
    },
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iters", type=int, default=CONFIG["train"]["iters"])
    p.add_argument("--out", default="runs/py-swap2")
    p.add_argument("--png", default="swap2.png")
    args = p.parse_args()

    losses = []
    run = neural_oc.train(
        CONFIG,
        out=args.out,
        iters=args.iters,
        callback=lambda row: losses.append((row["iteration"], row["train"]["loss"])),
    )
    report = run.eval()
    print(f"l+G = {report['l_plus_G']:.4f}, l = {report['l']:.4f}, G = {report['G']:.4f}")

    t, x, u = run.rollout(nt=50)  # x: (51, d), two agents (x, y) each
    fig, (paths, curve) = plt.subplots(1, 2, figsize=(10, 4.5))
    agents = x.shape[1] // 2
    for i in range(agents):
        paths.plot(x[:, 2 * i], x[:, 2 * i + 1], label=f"agent {i + 1}")
        paths.plot(x[0, 2 * i], x[0, 2 * i + 1], "o", color="k")
    paths.set_aspect("equal")
    paths.set_title("closed-loop paths")
    paths.legend()
    its, loss = zip(*losses)
    curve.semilogy(its, loss)
    curve.set_xlabel("iteration")
    curve.set_title("training loss")
    fig.tight_layout()
    fig.savefig(args.png, dpi=120)
    print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
