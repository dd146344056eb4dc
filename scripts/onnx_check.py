"""The exported feedback law in the ONNX ecosystem (issue 26): onnx.checker accepts every model
in DIR, onnxruntime loads it with no custom operator and reproduces the Controller's samples
(DIR/NAME.json, written by tests/onnx_export.rs with NEURAL_OC_ONNX_FIXTURES=DIR), a closed
loop through onnxruntime ends where the Controller's ends (point agents, f = u), and one
corridor control through onnxruntime's Python API is timed.

    python3 scripts/onnx_check.py DIR
"""

import json
import pathlib
import sys
import timeit

import numpy as np
import onnx
import onnxruntime as ort


def relative(a, b):
    """max over rows of |a - b|_inf / |b|_inf"""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    diff = np.abs(a - b).max(axis=1)
    scale = np.maximum(np.abs(b).max(axis=1), np.finfo(np.float64).tiny)
    return float((diff / scale).max())


def closed_loop(sess, x0, nt):
    """RK4 of x' = u(t, x) on [0, 1]: the point agents' dynamics."""
    x, h = np.asarray(x0, np.float32)[None, :], np.float32(1.0 / nt)

    def f(t, z):
        return sess.run(["control"], {"t": np.array([[t]], np.float32), "x": z})[0]

    for k in range(nt):
        t = np.float32(k * h)
        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * (k2 + k3) + k4)
    return x[0]


def main(folder):
    failures = 0
    models = sorted(pathlib.Path(folder).glob("*.onnx"))
    if not models:
        print(f"no .onnx file in {folder}")
        return 1
    for path in models:
        name = path.stem
        model = onnx.load(str(path))
        onnx.checker.check_model(model, full_check=True)
        domains = {n.domain for n in model.graph.node}
        assert domains <= {""}, f"{name}: custom operator domains {domains}"
        meta = {p.key: p.value for p in model.metadata_props}
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        data = json.loads(path.with_suffix(".json").read_text())
        s = data["samples"]
        t = np.array([[v["t"]] for v in s], np.float32)
        x = np.array([v["x"] for v in s], np.float32)
        u, phi, grad = sess.run(["control", "value", "gradient"], {"t": t, "x": x})
        tol = 1e-4 if int(meta["state_dim"]) > 100 else 1e-5
        errs = {
            "control": relative(u, np.array([v["control"] for v in s])),
            "value": relative(phi, np.array([[v["value"]] for v in s])),
            "gradient": relative(grad, np.array([v["gradient"] for v in s])),
        }
        if meta.get("state_names", "").startswith("agent"):
            errs["closed loop"] = relative(closed_loop(sess, data["x0"], data["nt"]), np.array(data["end"]))
        bad = {k: e for k, e in errs.items() if e > (1e-4 if k == "closed loop" else tol)}
        failures += bool(bad)
        shown = ", ".join(f"{k} {e:.2e}" for k, e in errs.items())
        print(f"{'FAIL' if bad else 'ok'}: {name} ({path.stat().st_size} bytes, problem {meta['problem']}): {shown}")
        if name == "corridor":
            one = {"t": t[:1], "x": x[:1]}
            calls = 2000
            best = min(timeit.repeat(lambda: sess.run(["control"], one), number=calls, repeat=5))
            print(f"corridor: one control through onnxruntime's Python API: {best / calls * 1e6:.1f} us")
    print(f"onnx_check: {len(models) - failures} passed, {failures} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
