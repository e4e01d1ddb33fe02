"""`gp3 eval-nets`: the scores themselves, the states it asks ψ about, and clear errors."""

import json

import jax
import numpy as np
import pytest

from gp3jax import cli
from gp3jax.nets import io as nets_io, prehensile
from gp3jax.training import eval_nets, metrics
from tiny_nets import TINY


def test_binary_metrics_by_hand():
    m = metrics.binary_metrics(np.array([0.9, 0.2, 0.7, 0.4]), np.array([True, False, False, True]))
    assert m["n"] == 4 and m["accuracy"] == 0.5 and m["precision"] == 0.5 and m["recall"] == 0.5
    assert m["false_prehensile"] == 0.25 and m["positives"] == 0.5
    assert m["ece"] == pytest.approx((0.1 + 0.2 + 0.7 + 0.6) / 4)
    perfect = metrics.binary_metrics(np.array([1.0, 0.0, 1.0]), np.array([True, False, True]))
    assert perfect["accuracy"] == 1 and perfect["ece"] == 0 and perfect["false_prehensile"] == 0
    assert metrics.binary_metrics(np.zeros(0), np.zeros(0, bool)) == {"n": 0}
    with pytest.raises(ValueError, match="alike"):
        metrics.binary_metrics(np.zeros(3), np.zeros(2, bool))


def test_safe_threshold_trades_recall_for_fewer_false_answers():
    prob = np.array([0.95, 0.9, 0.8, 0.7, 0.6, 0.2])
    truth = np.array([True, True, False, True, False, False])
    t = metrics.safe_threshold(prob, truth, max_false=0.0)
    assert t["threshold"] == 0.8 and t["recall"] == 2 / 3 and t["false_prehensile"] == 0  # 0.8 itself is "not"
    assert metrics.safe_threshold(prob, truth, max_false=0.5)["threshold"] == 0.5
    assert metrics.safe_threshold(np.ones(2), np.zeros(2, bool))["threshold"] is None


def test_scene_states_cover_every_seen_slot_of_every_rollout():
    cfg = eval_nets.EvalConfig(scenes=1, scenarios=(2,), pairs_per_scene=2, num_points=128)
    rec = eval_nets.scene_states(2, 0, cfg)
    n = len(rec["sim"])
    assert rec["points"].shape == (n, 128, 4) and rec["valid"].shape == (n, 128)
    assert rec["is_target"].sum() <= 2 and n > 2  # each rollout asks about its target and its neighbours
    assert rec["oracle"].dtype == bool and set(np.unique(rec["viewpoint"])) <= set(range(7))
    feature = rec["points"][..., 3][rec["valid"]]
    assert set(np.unique(feature)) <= {-1.0, 0.0, 1.0}
    # "pair" context: each state holds at most the target (1), one other object (0) and the background (-1)
    for r in range(n):
        f = rec["points"][r, :, 3][rec["valid"][r]]
        assert (f == 1).any() or rec["is_target"][r]
    again = eval_nets.scene_states(2, 0, cfg)
    np.testing.assert_array_equal(again["sim"], rec["sim"])  # the same scene, rollouts and labels


def test_evaluate_reports_every_split(monkeypatch):
    params = prehensile.init(jax.random.key(0), TINY)
    cfg = eval_nets.EvalConfig(scenes=1, scenarios=(1, 3), pairs_per_scene=2, num_points=128)
    out = eval_nets.evaluate(params, TINY, cfg, progress=False)
    n = out["overall"]["vs_sim"]["n"]
    assert n == sum(out["per_scenario"][s]["vs_sim"]["n"] for s in ("1", "3"))
    assert n == sum(v["vs_sim"]["n"] for v in out["per_viewpoint"].values())
    assert out["overall"]["vs_oracle"]["n"] == n and 0.5 <= out["overall"]["sim_vs_oracle"] <= 1
    assert out["config"]["net"] == "tiny" and out["config"]["scenarios"] == [1, 3]
    json.dumps(out)


def test_bad_input_is_refused(tmp_path, capsys):
    with pytest.raises(ValueError, match="positive"):
        eval_nets.EvalConfig(scenes=0)
    with pytest.raises(ValueError, match="scenarios"):
        eval_nets.EvalConfig(scenarios=(4,))
    bad = tmp_path / "psi.npz"
    bad.write_bytes(b"PK\x03\x04 truncated")
    assert cli.main(["eval-nets", "--weights", str(bad), "--scenes", "1"]) == 2
    assert str(bad) in capsys.readouterr().err
    assert cli.main(["eval-nets", "--weights", str(tmp_path / "missing.npz")]) == 2
    assert "no such weight file" in capsys.readouterr().err


def test_cli_writes_results(tmp_path, capsys):
    path = tmp_path / "psi.npz"
    nets_io.save_params(path, prehensile.init(jax.random.key(1), TINY), TINY, "prehensile")
    out = tmp_path / "nets.json"
    assert cli.main(["eval-nets", "--weights", str(path), "--scenes", "1", "--scenarios", "1",
                     "--pairs-per-scene", "1", "--num-points", "128", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["per_scenario"]["1"]["vs_sim"]["n"] == result["overall"]["vs_sim"]["n"] > 0
    assert "scenario 1" in capsys.readouterr().out
