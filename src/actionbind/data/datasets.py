"""In-memory training transitions and evaluation paths, gathered by index tensors.

Frames stay uint8 (CHW) in one contiguous tensor; a batch is a gather plus one conversion to float in
[0, 1]. There is no per-item Python work in the training loop. Actions are encoded once at load time.
"""

from __future__ import annotations

import numpy as np
import torch

from actionbind.data.hdf5 import Episodes, load_episodes
from actionbind.envs.gridworld import NUM_OBJECTS, position_action
from actionbind.errors import ActionbindError


def check_fits(model_cfg, channels: int, action_dim: int, image_size: int, encoding: str, source: str) -> None:
    """Raise a one-line error when observations or actions of ``source`` do not fit the model config."""
    if channels != model_cfg.in_channels:
        raise ActionbindError(f"{source}: observations have {channels} channels but model.in_channels is "
                              f"{model_cfg.in_channels}")
    if action_dim != model_cfg.action_dim:
        raise ActionbindError(f"{source}: actions encoded as {encoding!r} have {action_dim} dims but "
                              f"model.action_dim is {model_cfg.action_dim}")
    if image_size != model_cfg.image_size:
        raise ActionbindError(f"{source}: frames are {image_size} px but model.image_size is {model_cfg.image_size}")


def num_actions(ep: Episodes) -> int:
    """Size of the dataset's discrete action space (attribute ``num_actions``; Atari files default to 6)."""
    if "num_actions" in ep.attrs:
        return int(ep.attrs["num_actions"])
    return 6 if "ram" in ep.extras else 4 * NUM_OBJECTS


def check_action_range(source, actions: np.ndarray, n: int) -> None:
    """Raise a one-line error when a raw action [E, T] lies outside ``0..n-1`` (an encoding would index past its
    table, or, below 0, silently wrap to the last object)."""
    bad = (actions < 0) | (actions >= n)
    if bad.any():
        e, t = np.argwhere(bad)[0]
        raise ActionbindError(f"{source}: dataset actions holds {int(actions[e, t])} at episode {e}, step {t} "
                              f"({int(bad.sum())} of {bad.size} actions); expected 0..{n - 1} (num_actions {n})")


def encode_actions(ep: Episodes, encoding: str) -> np.ndarray:
    """float32 [E, T, A]: ``position`` (the 14-dim grid-world vector) or ``onehot``."""
    if encoding in ("position", "onehot"):
        check_action_range(ep.path, ep.actions, num_actions(ep))
    if encoding == "position":
        if "positions" not in ep.extras:
            raise ActionbindError(f"{ep.path}: action_encoding 'position' needs object positions, "
                                  "which this dataset does not store (use onehot)")
        return position_action(ep.actions, ep.extras["positions"][:, :-1])
    if encoding == "onehot":
        return np.eye(num_actions(ep), dtype=np.float32)[ep.actions]
    raise ActionbindError(f"unknown action encoding {encoding!r}; expected position or onehot")


def frames_chw(ep: Episodes) -> torch.Tensor:
    """uint8 [E, F, C, H, W] (converted once from HWC when needed)."""
    frames = torch.from_numpy(ep.frames)
    if ep.attrs.get("frame_layout", "HWC") == "HWC":
        frames = frames.permute(0, 1, 4, 2, 3).contiguous()
    return frames


class FrameStore:
    """All frames of a dataset as uint8 [E*F, C, H, W]; observations are stacks of consecutive frames.

    Args:
        ep: the episodes, as loaded (HWC frames are converted to CHW once).
        device: where the frames live.
    """

    def __init__(self, ep: Episodes, device: str | torch.device = "cpu"):
        f = frames_chw(ep)                                       # [E, F, C, H, W]
        self.E, self.F = f.shape[:2]
        self.frames = f.reshape(self.E * self.F, *f.shape[2:]).to(device)  # [E*F, C, H, W]
        self.stack = ep.frame_stack
        self.device = torch.device(device)

    def obs(self, frame_index: torch.Tensor, raw: bool = False) -> torch.Tensor:
        """Observations starting at frame indices [B] -> float [B, C*stack, H, W] in [0, 1] (``raw``: the
        uint8 frames, which the world models' encoders also take, converting them in their first layer)."""
        if self.stack == 1:
            x = self.frames[frame_index]
        else:
            x = torch.cat([self.frames[frame_index + s] for s in range(self.stack)], 1)
        return x if raw else x.float().div_(255.0)

    def obs_at(self, episode: torch.Tensor, t: int | torch.Tensor) -> torch.Tensor:
        return self.obs(episode * self.F + t)


class TransitionSet:
    """Training samples (obs_t, action_t, obs_t+1) over every step t of every episode.

    Args:
        ep: the episodes, as loaded.
        action_encoding: ``position`` or ``onehot`` (see :func:`encode_actions`).
        device: where frames and actions live.
    """

    def __init__(self, ep: Episodes, action_encoding: str, device: str | torch.device = "cpu"):
        self.store = FrameStore(ep, device)
        T = ep.steps
        acts = encode_actions(ep, action_encoding)               # [E, T, A]
        self.actions = torch.from_numpy(acts.reshape(-1, acts.shape[-1])).to(device)  # [E*T, A]
        e, t = np.divmod(np.arange(ep.num_episodes * T), T)
        self.base = torch.from_numpy(e * self.store.F + t).to(device)  # [E*T] frame index of obs_t
        self.action_dim = acts.shape[-1]
        self.channels = ep.channels

    @classmethod
    def for_training(cls, cfg, device: str | torch.device = "cpu") -> "TransitionSet":
        """The training transitions of a TrainConfig, checked against its model config."""
        ep = load_episodes(cfg.train_data, cfg.max_train_episodes or None)
        data = cls(ep, cfg.action_encoding, device)
        check_fits(cfg.model, data.channels, data.action_dim, ep.frames.shape[-2], cfg.action_encoding,
                   cfg.train_data)
        return data

    def __len__(self) -> int:
        return len(self.actions)

    def batch(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Model inputs (obs_t, action_t, obs_t+1) of samples [B]: observations uint8 [B, C, H, W], which the
        encoders take as they are (converting them in their first layer), actions float [B, A]."""
        f = self.base[idx]
        return self.store.obs(f, raw=True), self.actions[idx], self.store.obs(f + 1, raw=True)


class PathSet:
    """Evaluation paths: obs_0, the actions a_0..a_{T-1}, and every later observation and state id.

    Args:
        ep: the eval episodes, as loaded.
        action_encoding: ``position`` or ``onehot`` (see :func:`encode_actions`).
        device: where frames and actions live.
    """

    def __init__(self, ep: Episodes, action_encoding: str, device: str | torch.device = "cpu"):
        self.store = FrameStore(ep, device)
        self.actions = torch.from_numpy(encode_actions(ep, action_encoding)).to(device)  # [E, T, A]
        self.state_ids = ep.state_ids                            # [E, T+1, ...] or None
        self.steps = ep.steps
        self.num_episodes = ep.num_episodes
        self.channels = ep.channels
        self.action_dim = self.actions.shape[-1]

    def obs(self, episodes: torch.Tensor, t: int) -> torch.Tensor:
        return self.store.obs_at(episodes, t)
