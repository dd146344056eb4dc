"""Every call of the package on the shipped corridor run and on short trainings: shapes,
dtypes, errors, and the same numbers as the CLI."""

import copy
import json

import numpy as np
import pytest

import neural_oc
from conftest import CORRIDOR, SMALL, cli, reference_file, safetensors_tensors, without_time

X0 = [-2.0, -2.0, 2.0, -2.0]


def test_scenarios_list_the_shipped_problems():
    names = neural_oc.scenarios()
    assert "corridor" in names and "lq" in names and "swarm50" in names


def test_help_documents_the_calls():
    calls = [neural_oc.train, neural_oc.Run.eval, neural_oc.Run.rollout, neural_oc.Controller.control]
    calls += [neural_oc.Run.eval_states, neural_oc.Run.baseline, neural_oc.Run.compare, neural_oc.Run.plot]
    for f in calls:
        assert f.__doc__ and len(f.__doc__) > 40, f


def test_run_config_and_metrics(corridor):
    config = corridor.config
    assert config["problem"]["name"] == "corridor"
    assert config["train"]["iters"] == 1800
    rows = corridor.metrics()
    assert rows and rows[-1]["iteration"] == 1800
    assert "train" in rows[0] and "lr" in rows[0]


def test_eval_is_the_cli_json(corridor):
    ours = corridor.eval()
    assert set(ours) >= {"l_plus_G", "l", "G", "HJt", "HJfin", "HJgrad", "Q", "W"}
    theirs = json.loads(cli("eval", "--checkpoint", str(CORRIDOR), "--json").stdout)
    assert ours == theirs
    x0 = "-1.5,-2,2,-2"
    theirs = json.loads(cli("eval", "--checkpoint", str(CORRIDOR), "--json", "--x0", x0, "--nt", "20").stdout)
    assert corridor.eval([-1.5, -2.0, 2.0, -2.0], nt=20) == theirs


def test_eval_with_a_shock_string_or_tuple(corridor):
    a = corridor.eval(shock="0.5:0.1,0,0,-0.1")
    b = corridor.eval(shock=(0.5, [0.1, 0.0, 0.0, -0.1]))
    assert a == b
    assert a != corridor.eval()


def test_rollout_shapes_and_start(corridor):
    t, x, u = corridor.rollout(nt=10)
    assert t.shape == (11,) and x.shape == (11, 4) and u.shape == (11, 4)
    assert t[0] == 0.0 and abs(t[-1] - 1.0) < 1e-6
    np.testing.assert_array_equal(x[0], np.array(X0, dtype=np.float32))
    t2, x2, _ = corridor.rollout(x0=[-1.5, -2.0, 2.0, -2.0], nt=10)
    assert not np.array_equal(x2, x)
    with pytest.raises(neural_oc.DimensionError):
        corridor.rollout(x0=[1.0, 2.0])
    with pytest.raises(neural_oc.InvalidInputError):
        corridor.rollout(nt=0)


def test_rollout_ends_where_the_controller_steps(corridor):
    ctl = corridor.controller()
    x = np.array(X0, dtype=np.float32)
    for k in range(20):
        x = ctl.step(k / 20, x, 1 / 20)
    _, xs, _ = corridor.rollout(nt=20)
    np.testing.assert_allclose(xs[-1], x, rtol=0, atol=1e-6)


def test_controller_shapes_and_dtypes(corridor):
    ctl = corridor.controller()
    assert (ctl.state_dim, ctl.control_dim) == (4, 4)
    for dtype in [np.float32, np.float64]:
        x = np.array(X0, dtype=dtype)
        X = np.tile(x, (5, 1)) + np.linspace(0, 1, 5, dtype=dtype)[:, None]
        for name, one, many in [
            ("control", (4,), (5, 4)),
            ("gradient", (5,), (5, 5)),
            ("value", (), (5,)),
        ]:
            f = getattr(ctl, name)
            a, b = f(0.3, x), f(0.3, X)
            assert a.shape == one and a.dtype == dtype, (name, dtype)
            assert b.shape == many and b.dtype == dtype, (name, dtype)
        s = ctl.step(0.1, X, 0.05)
        assert s.shape == (5, 4) and s.dtype == dtype
    # lists and integers are read as float64
    assert ctl.control(0.0, [-2, -2, 2, -2]).dtype == np.float64


def test_batches_equal_one_state_at_a_time(corridor):
    ctl = corridor.controller()
    rng = np.random.default_rng(3)
    # a batch goes through the batched kernel (matrix products over row blocks, several
    # threads' chunks for 300 rows), one state through the one-state loops
    X = rng.normal(size=(300, 4)).astype(np.float32) * 2
    for name in ["control", "gradient", "value"]:
        f = getattr(ctl, name)
        batch = f(0.4, X)
        rows = np.stack([f(0.4, x) for x in X])
        # float32 rounding, summed in another order: 1e-6 of the largest entry
        np.testing.assert_allclose(batch, rows, rtol=0, atol=1e-6 * np.abs(rows).max(), err_msg=name)
    steps = np.stack([ctl.step(0.2, x, 0.1) for x in X])
    np.testing.assert_allclose(ctl.step(0.2, X, 0.1), steps, rtol=0, atol=1e-6 * np.abs(steps).max())
    # non-contiguous input
    Xt = np.asfortranarray(X)
    np.testing.assert_array_equal(ctl.control(0.4, Xt), ctl.control(0.4, X))


def test_control_is_minus_grad_x_for_the_corridor(corridor):
    # the corridor's agents are ż = u, L = ½|u|²: u* = −∇ₓΦ (paper eq. (4))
    ctl = corridor.controller()
    x = np.array(X0, dtype=np.float64)
    np.testing.assert_allclose(ctl.control(0.2, x), -ctl.gradient(0.2, x)[:4], rtol=1e-6)


def test_gradient_is_the_finite_difference_of_the_value(corridor):
    ctl = corridor.controller()
    rng = np.random.default_rng(7)
    h = 1e-2
    for _ in range(5):
        x = (rng.normal(size=4) * 1.5).astype(np.float64)
        t = float(rng.uniform(0.1, 0.9))
        g = ctl.gradient(t, x)
        fd = np.empty(5)
        for i in range(4):
            e = np.zeros(4)
            e[i] = h
            fd[i] = (float(ctl.value(t, x + e)) - float(ctl.value(t, x - e))) / (2 * h)
        fd[4] = (float(ctl.value(t + h, x)) - float(ctl.value(t - h, x))) / (2 * h)
        # Φ is float32: a central difference of step h carries about 1e-7 |Φ| / h of rounding
        scale = 1e-7 * abs(float(ctl.value(t, x))) / h
        np.testing.assert_allclose(g, fd, rtol=2e-3, atol=5e-3 + 10 * scale)


def test_wrong_shapes_raise_dimension_error(corridor):
    ctl = corridor.controller()
    for bad in [np.zeros(3), np.zeros((2, 5)), np.zeros((2, 2, 4))]:
        with pytest.raises(neural_oc.DimensionError, match=r"expected shape \(4,\) or \(n, 4\)"):
            ctl.control(0.0, bad)
    assert issubclass(neural_oc.DimensionError, neural_oc.Error)


def test_errors_are_typed_with_the_cli_messages(tmp_path, small_toml):
    with pytest.raises(neural_oc.CheckpointError) as e:
        neural_oc.Run(tmp_path / "nothing")
    assert e.value.path.endswith("nothing")

    config = copy.deepcopy(SMALL)
    config["model"]["width"] = 0
    with pytest.raises(neural_oc.ConfigError, match="model.width") as e:
        neural_oc.train(config, out=tmp_path / "a")
    assert (e.value.file, e.value.key) == ("<config dict>", "model.width")

    bad = tmp_path / "bad.toml"
    bad.write_text(small_toml.read_text().replace("width = 8", "width = 0"))
    with pytest.raises(neural_oc.ConfigError) as e:
        neural_oc.train(bad, out=tmp_path / "b")
    assert (e.value.file, e.value.key) == (str(bad), "model.width")

    config = copy.deepcopy(SMALL)
    config["train"]["bogus"] = 1
    with pytest.raises(neural_oc.ConfigError, match="bogus") as e:
        neural_oc.train(config, out=tmp_path / "c")
    assert e.value.file == "<config dict>"

    config = copy.deepcopy(SMALL)
    config["problem"]["name"] = "nowhere"
    with pytest.raises(neural_oc.ConfigError, match="corridor"):
        neural_oc.train(config, out=tmp_path / "d")

    with pytest.raises(neural_oc.DeviceError, match="allowed"):
        neural_oc.train(SMALL, out=tmp_path / "e", device="abacus")

    with pytest.raises(neural_oc.IoError):
        neural_oc.train(tmp_path / "absent.toml")

    for cls in [neural_oc.ConfigError, neural_oc.CheckpointError, neural_oc.DeviceError, neural_oc.IoError]:
        assert issubclass(cls, neural_oc.Error)


def test_dict_config_trains_as_its_toml(tmp_path, small_toml):
    a = neural_oc.train(SMALL, out=tmp_path / "dict", progress=False)
    b = neural_oc.train(small_toml, out=tmp_path / "toml", progress=False)
    assert a.config == b.config
    assert without_time(a.metrics()) == without_time(b.metrics())
    assert len(a.metrics()) == 6


def test_train_and_resume_are_the_cli_numbers(tmp_path, small_toml):
    ours = neural_oc.train(small_toml, out=tmp_path / "py", iters=4, seed=5, progress=False)
    cli("train", "--config", str(small_toml), "--iters", "4", "--seed", "5", "--out", str(tmp_path / "cli"), "--quiet")
    theirs = neural_oc.Run(tmp_path / "cli")
    assert without_time(ours.metrics()) == without_time(theirs.metrics())
    assert ours.eval() == theirs.eval()
    # the parameters bit for bit (the checkpoint files also hold burn's per-process ids)
    ours.export(tmp_path / "py.safetensors")
    theirs.export(tmp_path / "cli.safetensors")
    assert safetensors_tensors(tmp_path / "py.safetensors") == safetensors_tensors(tmp_path / "cli.safetensors")

    resumed = ours.resume(iters=7, progress=False)
    cli("train", "--resume", str(tmp_path / "cli"), "--iters", "7", "--quiet")
    assert [r["iteration"] for r in resumed.metrics()] == list(range(1, 8))
    assert without_time(resumed.metrics()) == without_time(theirs.metrics())
    assert resumed.eval() == theirs.eval()
    resumed.export(tmp_path / "py7.safetensors")
    theirs.export(tmp_path / "cli7.safetensors")
    assert safetensors_tensors(tmp_path / "py7.safetensors") == safetensors_tensors(tmp_path / "cli7.safetensors")

    with pytest.raises(neural_oc.InvalidInputError, match="iteration 7"):
        resumed.resume(iters=7)


def test_callback_gets_every_logged_row(tmp_path):
    rows = []
    run = neural_oc.train(SMALL, out=tmp_path / "cb", callback=rows.append, progress=False)
    assert without_time(rows) == without_time(run.metrics())


def test_a_callback_that_raises_stops_after_a_checkpoint(tmp_path):
    def stop(row):
        if row["iteration"] == 3:
            raise RuntimeError("enough")

    with pytest.raises(RuntimeError, match="enough") as e:
        neural_oc.train(SMALL, out=tmp_path / "stop", callback=stop, progress=False)
    assert "iteration 3" in str(e.value.__cause__)
    state = json.loads((tmp_path / "stop" / "state.json").read_text())
    assert state["iteration"] == 3
    assert len(neural_oc.Run(tmp_path / "stop").resume(progress=False).metrics()) == 6


def test_export_and_import_round_trip(tmp_path, corridor):
    corridor.export(tmp_path / "corridor.safetensors")
    back = neural_oc.import_weights(tmp_path / "corridor.safetensors", tmp_path / "back")
    assert back.eval() == corridor.eval()
    corridor.export(tmp_path / "corridor.onnx", outputs=["control", "value"])
    assert (tmp_path / "corridor.onnx").stat().st_size > 1000
    with pytest.raises(neural_oc.Error, match="already holds a run"):
        neural_oc.import_weights(tmp_path / "corridor.safetensors", tmp_path / "back")


def test_reference_corridor_weights_give_the_published_costs(tmp_path):
    weights = reference_file("softcorridor.safetensors")
    run = neural_oc.import_weights(weights, tmp_path / "ref")
    report = run.eval(nt=50)
    # the reference's README: ℓ + G = 62.1864, ℓ = 61.9812, G = 0.2052 from x₀ with n_t = 50
    assert round(report["l_plus_G"], 4) == 62.1864
    assert round(report["l"], 4) == 61.9812
    assert round(report["G"], 4) == 0.2052


def test_the_safety_filter_changes_only_what_it_must(corridor):
    # Far apart (x₀: the agents 4 apart, r = 0.5) the filtered control is u*; two agents 1.02
    # apart (below 2r(1 + margin)) and driven into each other get a control that separates
    # them: ḣ = n·(u₁ − u₂) ≥ −γh > 0 along n = (p₁ − p₂)/|p₁ − p₂|.
    plain, safe = corridor.controller(), corridor.controller(safety_filter=True)
    x = np.array(X0)
    np.testing.assert_array_equal(safe.control(0.0, x), plain.control(0.0, x))
    close = np.array([-0.51, 0.0, 0.51, 0.0])
    u = safe.control(0.5, close)
    assert (u[0] - u[2]) * -1.0 > 0.0, u
    assert not np.allclose(u, plain.control(0.5, close))
    # batches filter each state
    np.testing.assert_allclose(safe.control(0.5, np.stack([close, x]))[0], u, rtol=1e-6)


def test_the_safety_filter_takes_its_settings_as_a_dict(corridor):
    # gamma: how fast a barrier may be approached (ḣ ≥ −γh). Two agents 1.2 apart, driven
    # into each other: a smaller γ leaves less of the approach.
    close = np.array([-0.6, 0.0, 0.6, 0.0])
    default = corridor.controller(safety_filter=True).control(0.5, close)
    same = corridor.controller(safety_filter={"gamma": 20.0}).control(0.5, close)
    slow = corridor.controller(safety_filter={"gamma": 2, "max_splits": 0}).control(0.5, close)
    np.testing.assert_array_equal(same, default)
    assert (slow[2] - slow[0]) > (default[2] - default[0]), (slow, default)
    with pytest.raises(neural_oc.ConfigError) as bad:
        corridor.controller(safety_filter={"gama": 2})
    assert "gama" in str(bad.value) and bad.value.file == "safety_filter"
    with pytest.raises(neural_oc.ConfigError) as bad:
        corridor.controller(safety_filter={"gamma": -1})
    assert bad.value.key == "gamma"
    with pytest.raises(neural_oc.ConfigError):
        corridor.controller(safety_filter={"gamma": "fast"})
    with pytest.raises(neural_oc.InvalidInputError):
        corridor.controller(safety_filter="yes")
    # the same dict reaches certify and compare
    report = corridor.certify(safety_filter={"gamma": 5})
    assert report["safety_filter"] is True
    assert report["interventions"]["corrected"] > corridor.certify(safety_filter=True)[
        "interventions"
    ]["corrected"]
