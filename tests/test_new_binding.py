"""A new binding is one class and one line: defined here, registered with ``register_binding``, it trains an
epoch and evaluates through the CLI, for the image model and for the factored model, with no other file changed."""

import json
import math

import pytest

from actionbind import cli
from actionbind.config import FWMConfig, ModelConfig
from actionbind.errors import ActionbindError
from actionbind.kinds import BINDINGS, binding_names, register_binding, unregister_binding
from actionbind.models.bindings import Binding


class Half(Binding):
    """Every slot receives half of the action vector."""

    name = "half"

    def route(self, model, z, action):
        B, K = z.shape[:2]
        return 0.5 * action[:, None].expand(B, K, action.shape[-1])              # [B, K, A]


@pytest.fixture
def half():
    spec = register_binding(Half())                                           # the one line a user writes
    yield spec
    unregister_binding(spec.name)


def main(capsys, *args) -> str:
    assert cli.main([str(a) for a in args]) == 0, capsys.readouterr().err
    return capsys.readouterr().out


def epochs(run) -> list[dict]:
    return [r for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if "epoch" in r]


def test_unregistered_names_are_refused():
    with pytest.raises(ActionbindError, match="--model.binding must be one of copy, indexed, soft, hard, got 'half'"):
        ModelConfig(binding="half")
    with pytest.raises(ActionbindError, match="--model.binding must be one of copy, soft, got 'hard'"):
        FWMConfig(binding="hard")
    with pytest.raises(ActionbindError, match="taken"):
        register_binding(BINDINGS["copy"])


def test_new_binding_trains_and_evaluates_through_the_cli(half, shapes_data, tmp_path, capsys):
    assert binding_names("cswm")[-1] == binding_names("fwm")[-1] == "half"
    train, ev = shapes_data
    out = main(capsys, "train", "shapes-cswm", "--train-data", train, "--eval-data", ev, "--epochs", 1,
               "--batch-size", 100, "--max-train-episodes", 2, "--fit-check", 0, "--model.binding", "half",
               "--model.hidden", 32, "--model.cnn-hidden", 8, "--precision", "fp32", "--out-dir", tmp_path,
               "--run-name", "half")
    run = tmp_path / "half"
    assert "1-step H@1" in out                                                # the end-of-training evaluation
    assert json.loads((run / "config.json").read_text())["model"]["binding"] == "half"
    assert len(epochs(run)) == 1 and math.isfinite(epochs(run)[0]["loss"])
    out = main(capsys, "eval", run, "--ks", 1, "--json", tmp_path / "eval.json")
    res = json.loads((tmp_path / "eval.json").read_text())
    assert "1-step H@1" in out and set(res["horizons"]) == {"1", "5", "10"}
    assert all(0 <= r["hits@1"] <= 1 and 0 < r["mrr"] <= 1 for r in res["horizons"].values())

    import torch
    from actionbind.api import load_run

    m = load_run(run).model                                                   # the binding the model routes with
    z, a = torch.zeros(2, 5, 2), torch.ones(2, 14)
    assert isinstance(m.binding, Half) and torch.equal(m.route(z, a), torch.full((2, 5, 14), 0.5))


def test_new_binding_drives_the_factored_model(half, tmp_path, capsys):
    from test_bit_identity import write_pickplace

    train = write_pickplace(tmp_path / "train.h5", 3, 8, "train", "tower", 1)
    demos = write_pickplace(tmp_path / "demos.h5", 2, 6, "demos", "three-towers", 2)
    main(capsys, "train", "pickplace-fwm-l2", "--train-data", train, "--eval-data", "", "--epochs", 1,
         "--batch-size", 8, "--fit-check", 0, "--model.binding", "half", "--model.hidden", 32, "--model.edge-dim", 16,
         "--device", "cpu", "--out-dir", tmp_path, "--run-name", "half")
    run = tmp_path / "half"
    assert json.loads((run / "config.json").read_text())["model"] == {**json.loads(
        (run / "config.json").read_text())["model"], "kind": "fwm", "binding": "half", "layers": 2}
    assert len(epochs(run)) == 1 and math.isfinite(epochs(run)[0]["loss"])
    out = main(capsys, "eval", run, "--data", demos, "--no-simulate", "--copies", 2, "--probe-epochs", 1,
               "--probe-hidden", 16, "--device", "cpu")
    res = json.loads((run / "eval.json").read_text())
    assert "three-towers" in out and math.isfinite(res["tasks"]["three-towers"]["position"]["rmse"])
    assert 0 <= res["tasks"]["three-towers"]["ranking"]["3cm"]["hits@1"] <= 1
