"""Checks of a data file against a training config, from the file's metadata alone, before any work starts.

:func:`check_data` opens a file (no frames are read, only its raw actions) and raises a one-line error naming the
file, the mismatch and the fix when it cannot serve the config: wrong format for the model kind, another
environment than the preset's, images or crops of another size or channel count, another action space or actions
outside it, episodes shorter than the evaluation's horizon, or no state ids where the dedup needs them. Training
data that is an evaluation split gets a warning (:func:`warn_held_out_split`), and evaluation data that is a
training split too (:func:`warn_training_split`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from actionbind.errors import ActionbindError

ENV_FAMILIES = {"Shapes": "shapes", "Cubes": "cubes", "Pong": "pong", "SpaceInvaders": "spaceinvaders",
                "PickPlace": "pickplace"}
"""Substring of a file's ``env_id`` -> the environment family presets name in ``TrainConfig.env``."""


def env_family(env_id: str) -> str:
    """``actionbind/ShapesEval-v0`` -> ``shapes``; ``ALE/Pong-v5`` -> ``pong`` ("" when unknown)."""
    return next((fam for key, fam in ENV_FAMILIES.items() if key in str(env_id)), "")


def describe(path: str | Path, kind: str) -> dict[str, Any]:
    """Path, attributes and dataset shapes of a data file of model ``kind`` (cswm: episodes, fwm: pick and place),
    opened by the kind's spec (``open_data``); a kind's checks that read data open the file by its path."""
    from actionbind.data.hdf5 import decode_attr
    from actionbind.kinds import spec_for

    with spec_for(kind).load("open_data")(path) as f:
        return {"path": str(path), "attrs": {k: decode_attr(v) for k, v in f.attrs.items()},
                "shapes": {k: tuple(f[k].shape) for k in f.keys()}}


HELD_OUT = {"split": ("valid", "test", "eval"), "kind": ("demos",)}
"""File attributes that mark a split kept for evaluation: Atari ``split``, pick-and-place ``kind`` (the grid
worlds' eval splits come from their own env ids, ``...Eval-v0``)."""


def warn_held_out_split(path: str | Path, attrs: dict[str, Any]) -> None:
    """Warn (:class:`~actionbind.errors.ActionbindWarning`) when training data is a split the collectors write
    for evaluation: training goes on, but a model trained on its eval episodes scores them as seen."""
    _warn_split(path, attrs, HELD_OUT, "Eval-v", "train data {path} is an evaluation split (attribute {mark}); "
                "training goes on, but evaluating the model on these episodes will score episodes it has seen")


TRAINING = {"split": ("train",), "kind": ("train",)}
"""File attributes that mark a training split (Atari ``split``, pick-and-place ``kind``; the grid worlds' from
their env ids, ``...Train-v0``)."""


def warn_training_split(path: str | Path, attrs: dict[str, Any]) -> None:
    """Warn when evaluation data is a split the collectors write for training: its scores would be on episodes
    that a model trained on that split has seen."""
    _warn_split(path, attrs, TRAINING, "Train-v", "eval data {path} is a training split (attribute {mark}); "
                "evaluating goes on, but a model trained on this split has seen its episodes")


def _warn_split(path: str | Path, attrs: dict[str, Any], table: dict, env_mark: str, message: str) -> None:
    """The warning ``message`` when an attribute of ``table`` or the env id (containing ``env_mark``) marks the
    file; ``{mark}`` in it becomes ``key = value``."""
    import warnings

    from actionbind.errors import ActionbindWarning

    marks = [(k, attrs[k]) for k, split in table.items() if attrs.get(k) in split]
    if env_mark in str(attrs.get("env_id", "")):
        marks.append(("env_id", attrs["env_id"]))
    if marks:
        k, v = marks[0]
        warnings.warn(message.format(path=path, mark=f"{k} = {v!r}"), ActionbindWarning, stacklevel=5)


def _check_actions(path: str | Path, what: str, n_actions: int) -> None:
    """Every raw action of the file lies in 0..n_actions-1 (read here, before any folder is created)."""
    from actionbind.data.datasets import check_action_range
    from actionbind.data.hdf5 import open_dataset

    with open_dataset(path) as f:
        actions = f["actions"][()]
    check_action_range(what, actions, n_actions)


def check_data(cfg: Any, path: str | Path, role: str = "train", horizon: int = 10) -> dict[str, Any]:
    """Raise a one-line :class:`ActionbindError` when ``path`` cannot serve as ``role`` data ("train", "eval", or
    another name for the messages) of the TrainConfig ``cfg``; returns the file's description. Training data
    that passes but is an evaluation split gets a warning. The checks of the model kind are its spec's
    ``check_data`` (:func:`check_episodes`, :func:`check_pickplace`)."""
    info = _check_data(cfg, path, role, horizon)
    if role == "train":                        # after the errors: a file that cannot serve needs no warning
        warn_held_out_split(path, info["attrs"])
    elif role == "eval":
        warn_training_split(path, info["attrs"])
    return info


def _check_data(cfg: Any, path: str | Path, role: str, horizon: int) -> dict[str, Any]:
    from actionbind.kinds import spec_for

    m = cfg.model
    what = f"{role} data {path}"
    if not Path(path).exists():
        from actionbind.presets import collect_preset_for

        writer = collect_preset_for(path)
        raise ActionbindError(f"{what}: no such file (`actionbind collect {writer or 'PRESET'}` writes it)")
    spec = spec_for(m.kind)
    info = describe(path, spec.name)
    fam = env_family(info["attrs"].get("env_id", ""))
    if cfg.env and fam != cfg.env:
        raise ActionbindError(f"{what} comes from {info['attrs'].get('env_id')!r} but the config trains a {cfg.env} "
                              f"model (pick the {fam or 'matching'} preset, or pass --env {fam})")
    spec.load("check_data")(cfg, what, info, role, horizon)
    return info


def check_pickplace(cfg: Any, what: str, info: dict[str, Any], role: str, horizon: int) -> None:
    """A pick-and-place file against a factored model config: objects and channels of its states."""
    m = cfg.model
    crops = info["shapes"]["crops"]                              # [S, K, 2, 3, n, n]
    if crops[1] != m.num_slots or 7 * crops[2] != m.in_channels:
        raise ActionbindError(f"{what}: states hold {crops[1]} objects of {7 * crops[2]} channels, but "
                              f"--model.num-slots is {m.num_slots} and --model.in-channels is {m.in_channels}")


def check_episodes(cfg: Any, what: str, info: dict[str, Any], role: str, horizon: int) -> None:
    """An episode file (grid worlds, Atari) against an image model config: channels, image size, action space,
    and for eval data the episode length and the state ids a dedup needs."""
    m = cfg.model
    attrs, shapes = info["attrs"], info["shapes"]
    frames = shapes["frames"]                                    # [E, T + stack, ...]
    layout, stack = attrs.get("frame_layout", "HWC"), int(attrs.get("frame_stack", 1))
    channels = (frames[-1] if layout == "HWC" else frames[2]) * stack
    size = frames[2] if layout == "HWC" else frames[-1]
    if channels != m.in_channels:
        raise ActionbindError(f"{what}: observations have {channels} channels but --model.in-channels is "
                              f"{m.in_channels}")
    if size != m.image_size:
        raise ActionbindError(f"{what}: frames are {size} px but --model.image-size is {m.image_size}")
    steps = shapes["actions"][1]
    n_actions = int(attrs.get("num_actions", 6 if "ram" in shapes else 20))
    if cfg.action_encoding == "position":
        if "positions" not in shapes:
            raise ActionbindError(f"{what}: position-based actions need object positions, which this file does not "
                                  "store (use --action-encoding onehot)")
    elif n_actions != m.action_dim:
        raise ActionbindError(f"{what}: {n_actions} discrete actions but --model.action-dim is {m.action_dim}")
    _check_actions(info["path"], what, n_actions)
    if role == "eval":
        if steps < horizon:
            raise ActionbindError(f"{what}: episodes have {steps} steps, the evaluation rolls out {horizon}")
        if cfg.eval_dedup != "none" and not attrs.get("state_id"):
            raise ActionbindError(f"{what}: --eval-dedup {cfg.eval_dedup} needs state ids, which this file lacks")
