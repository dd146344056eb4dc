"""Run.eval_states, .baseline, .certify, .compare and .plot: the CLI's commands as calls, on the shipped
corridor run; shapes, dtypes, errors, and the CLI's own numbers (its --json) as the truth."""

import json
import shutil

import numpy as np
import pytest

import neural_oc
from conftest import CORRIDOR, cli

X0 = [-2.0, -2.0, 2.0, -2.0]
KEYS = {"l_plus_G", "l", "G", "HJt", "HJfin", "HJgrad", "Q", "W"}


def without(d: dict, *keys: str) -> dict:
    return {k: v for k, v in d.items() if k not in keys}


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_eval_states_columns_per_state(corridor, dtype):
    rng = np.random.default_rng(5)
    X = (np.array(X0) + 0.3 * rng.normal(size=(6, 4))).astype(dtype)
    X[0] = X0
    cols = corridor.eval_states(X, nt=20)
    assert set(cols) == KEYS
    for k, v in cols.items():
        assert v.shape == (6,) and v.dtype == np.float64, k
    np.testing.assert_allclose(cols["l_plus_G"], cols["l"] + cols["G"], rtol=1e-12)
    # one state's columns are `eval`'s of that state
    one = corridor.eval(X0, nt=20)
    for k in KEYS:
        assert cols[k][0] == pytest.approx(one[k], rel=1e-6, abs=1e-9), k
    # (d,) is one state
    single = corridor.eval_states(np.array(X0, dtype=dtype), nt=20)
    assert single["l"].shape == (1,)


def test_eval_states_means_are_the_cli_eval_states(corridor, tmp_path):
    X = np.array([X0, [-1.5, -2.0, 2.0, -2.0], [-2.0, -1.8, 2.1, -2.0]])
    csv = tmp_path / "states.csv"
    csv.write_text("\n".join(",".join(str(v) for v in row) for row in X))
    theirs = json.loads(cli("eval", "--checkpoint", str(CORRIDOR), "--states", str(csv), "--nt", "10", "--json").stdout)
    ours = corridor.eval_states(X, nt=10)
    for k in KEYS:
        assert ours[k].mean() == pytest.approx(theirs[k], rel=1e-5, abs=1e-7), k
    shocked = corridor.eval_states(X, nt=10, shock=(0.5, [0.1, 0.0, 0.0, -0.1]))
    assert not np.array_equal(shocked["l"], ours["l"])


def test_eval_states_errors(corridor):
    with pytest.raises(neural_oc.DimensionError, match=r"\(n, 4\)"):
        corridor.eval_states(np.zeros((3, 5)))
    with pytest.raises(neural_oc.InvalidInputError):
        corridor.eval_states(np.zeros((0, 4)))
    with pytest.raises(neural_oc.InvalidInputError, match="nt"):
        corridor.eval_states(np.zeros((2, 4)), nt=0)


def test_baseline_is_the_cli_json(corridor, tmp_path):
    ours = corridor.baseline(nt=10, out=tmp_path / "b.json")
    theirs = json.loads(cli("baseline", "--checkpoint", str(CORRIDOR), "--nt", "10", "--json").stdout)
    assert without(ours, "seconds", "times", "states", "controls") == without(theirs, "seconds")
    assert ours["times"].shape == (11,) and ours["states"].shape == (11, 4) and ours["controls"].shape == (10, 4)
    assert ours["states"].dtype == np.float64
    np.testing.assert_allclose(ours["states"][0], X0)
    saved = json.loads((tmp_path / "b.json").read_text())
    # the file holds the float32 numbers in their shortest decimal form
    np.testing.assert_array_equal(np.array(saved["states"], dtype=np.float32), ours["states"].astype(np.float32))
    # a shock re-solves from the network's state on the post-shock grid: 1 + 10 − ⌊0.5·10⌋ steps
    shocked = corridor.baseline(nt=10, shock="0.5:0.1,0,0,-0.1", warm_start=True)
    assert shocked["controls"].shape == (6, 4)
    with pytest.raises(neural_oc.InvalidInputError, match="t0"):
        corridor.baseline(t0=0.2, shock="0.5:0.1,0,0,-0.1")
    with pytest.raises(neural_oc.DimensionError):
        corridor.baseline([1.0, 2.0])


def test_certify_is_the_cli_json(corridor):
    ours = corridor.certify()
    theirs = json.loads(cli("eval", "--checkpoint", str(CORRIDOR), "--certify", "--json").stdout)
    assert ours == theirs
    # the shipped corridor passes: from x₀ and over its first 100 validation starts
    assert ours["certified"] is True and ours["check"]["n_starts"] == 100
    assert ours["check"]["starts"]["min_pair_distance_over_2r"] >= ours["pair_bound"]
    # x₀ with eval's default 50 steps is eval's own certificate
    assert ours["check"]["x0_eval_nt"]["min_pair_distance_over_2r"] == corridor.eval()["min_pair_distance_over_2r"]
    assert ours["safety_filter"] is False and "interventions" not in ours


def test_certify_with_the_safety_filter_is_the_cli_json(corridor):
    ours = corridor.certify(safety_filter=True)
    theirs = json.loads(
        cli("eval", "--checkpoint", str(CORRIDOR), "--certify", "--safety-filter", "--json").stdout
    )
    assert ours == theirs
    assert ours["certified"] is True and ours["safety_filter"] is True
    # one filtered control per RK4 stage and one at t = 1 (the path's last velocity), for x₀
    # on both grids and for each of the 100 starts; no step is split on the corridor
    assert ours["interventions"]["split_steps"] == 0
    nt_val = 32  # the shipped corridor's validation grid (its config.toml)
    per_path = lambda nt: 4 * nt + 1
    assert ours["interventions"]["calls"] == per_path(nt_val) + per_path(50) + 100 * per_path(nt_val)


def test_compare_is_the_cli_json_and_feeds_plot(corridor, tmp_path):
    # n_t = 10: the corridor's shocks at t = 0.1 are on its grid (before 1/n_t they are refused).
    ours = corridor.compare(nt=10, out=tmp_path / "table")
    theirs = json.loads(cli("compare", "--checkpoint", str(CORRIDOR), "--nt", "10", "--json").stdout)
    assert (ours["problem"], ours["nt"]) == (theirs["problem"], theirs["nt"]) == ("corridor", 10)
    assert [without(r, "seconds") for r in ours["rows"]] == [without(r, "seconds") for r in theirs["rows"]]
    assert {r["method"] for r in ours["rows"]} == {"NN", "baseline"}
    filtered = corridor.compare(nt=10, safety_filter=True)
    assert [r["method"] for r in filtered["rows"]] == ["NN", "NN + safety filter", "baseline"] * 3
    assert (tmp_path / "table" / "table.md").is_file()
    files = corridor.plot(tmp_path / "figs", from_compare=tmp_path / "table", size=(200, 200))
    assert isinstance(files, list) and files and all(p.is_file() for p in map(type(tmp_path), files))
    with pytest.raises(neural_oc.InvalidInputError, match="from_compare"):
        corridor.plot(tmp_path / "figs", from_compare=tmp_path / "table", x0=X0)
    with pytest.raises(neural_oc.InvalidInputError, match="nt"):
        corridor.compare(nt=1)


def test_plot_writes_the_figure(corridor, tmp_path):
    svg = corridor.plot(tmp_path / "a.svg", nt=10, size="240x240")
    assert str(svg) == str(tmp_path / "a.svg")
    assert (tmp_path / "a.svg").read_text().lstrip().startswith("<svg")
    corridor.plot(tmp_path / "b.png", nt=10, size=(120, 100), shock=(0.5, [0.1, 0, 0, -0.1]))
    assert (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"
    corridor.plot(tmp_path / "c.svg", nt=10, size=(120, 100), safety_filter=True)
    with pytest.raises(neural_oc.InvalidInputError):
        corridor.plot(tmp_path / "d.svg", shock="0.5:0.1,0,0,-0.1", safety_filter=True)
    with pytest.raises(neural_oc.Error, match="svg"):
        corridor.plot(tmp_path / "e.bmp")


def test_a_broken_run_config_names_its_file_and_key(tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(CORRIDOR, run_dir)
    run = neural_oc.Run(run_dir)
    config = run_dir / "config.toml"
    config.write_text(config.read_text().replace("width = 32", "width = 0"))
    calls = [
        lambda: run.eval_states(np.zeros((1, 4))),
        lambda: run.baseline(nt=4),
        lambda: run.compare(nt=4),
        lambda: run.plot(tmp_path / "x.svg"),
    ]
    for call in calls:
        with pytest.raises(neural_oc.ConfigError) as e:
            call()
        assert (e.value.file, e.value.key) == (str(config), "model.width")
