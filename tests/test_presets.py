"""The named paper settings: every preset builds, targets a paper row, and fits its data."""

import pytest

from actionbind import presets
from actionbind.config import FWMConfig, ModelConfig
from actionbind.errors import ActionbindError
from actionbind.models import build_model


@pytest.mark.parametrize("name", list(presets.TRAIN))
def test_every_training_preset_builds_its_model(name):
    desc, cfg = presets.TRAIN[name]
    assert desc and cfg.epochs >= 1
    model = build_model(cfg)
    assert type(model).__name__ == ("FactoredWorldModel" if isinstance(cfg.model, FWMConfig) else "WorldModel")


def test_paper_rows_and_table_shape():
    for row in presets.PAPER_TABLE1.values():
        assert len(row) == len(presets.TABLE1_COLUMNS) and all(len(c) == 2 and c[1] >= 0 for c in row)
    for name in ("shapes-cswm", "shapes-soft", "shapes-hard", "cubes-hard", "pong-cswm", "spaceinvaders-hard"):
        assert name in presets.TRAIN and presets.paper_row(name) is not None
    assert presets.paper_preset("shapes-hard-demo") == presets.paper_preset("shapes-hard-quick") == "shapes-hard"
    assert presets.paper_row("shapes-indexed") is None
    assert set(presets.PAPER_FIG1) == {f"pickplace-{b}-l{L}" for b in ("fwm", "soft") for L in (1, 2, 3, 4)}


def test_table1_settings_of_the_paper():
    hard = presets.get(presets.TRAIN, "cubes-hard", "train")
    assert (hard.lr, hard.epochs, hard.model.encoder) == (1e-4, 200, "large")
    shapes = presets.get(presets.TRAIN, "shapes-cswm", "train")
    assert (shapes.lr, shapes.epochs, shapes.batch_size, shapes.hinge_mode) == (5e-4, 100, 1024, "per_slot")
    assert isinstance(shapes.model, ModelConfig) and shapes.model.binding == "copy"
    pong = presets.get(presets.TRAIN, "pong-hard", "train")
    assert (pong.model.num_slots, pong.model.embed_dim, pong.action_encoding) == (3, 4, "onehot")


def test_training_presets_name_data_that_a_collect_preset_writes():
    written = {str(p) for _, c in presets.COLLECT.values() for p in presets.outputs(c)}
    for name, (_, cfg) in presets.TRAIN.items():
        assert cfg.train_data in written, name
        assert all(p in written for p in cfg.eval_data), name


def test_unknown_preset():
    with pytest.raises(ActionbindError, match="unknown train preset 'nope'"):
        presets.get(presets.TRAIN, "nope", "train")


def test_zero_shot_tasks_match_the_envs():
    from actionbind.envs.pickplace.tasks import ZERO_SHOT_TASKS

    assert presets.ZERO_SHOT_TASKS == ZERO_SHOT_TASKS
    ev = presets.get(presets.TRAIN, "pickplace-soft-l1", "train").eval_data
    assert ev == tuple(f"data/pickplace-demos-{t}.h5" for t in ZERO_SHOT_TASKS)


@pytest.mark.parametrize("table", [presets.COLLECT, presets.TRAIN], ids=["collect", "train"])
def test_preset_listing_keeps_descriptions_in_one_column(table):
    """`actionbind presets` and the verbs' preset lists: every description starts in the same column, the
    longest name (pickplace-demos-three-towers) included, with at least two spaces after each name."""
    from actionbind.cli import preset_lines
    lines = preset_lines(table).splitlines()
    assert len(lines) == len(table)
    starts = {line.index(desc) for line, (desc, _) in zip(lines, table.values())}
    assert starts == {2 + max(map(len, table)) + 2}
