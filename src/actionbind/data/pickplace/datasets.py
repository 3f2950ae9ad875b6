"""Pick-and-place data as model batches: training transitions and demo states, gathered by index tensors.

States stay as stored (uint8 crops [S, 6, 2, 3, 18, 18], boxes, held flags) in one tensor each, on the
training device; a batch gathers them and builds the float model input [B, 6, 14, 18, 18] with
:func:`factored_batch`, the torch twin of :func:`actionbind.envs.pickplace.observe.factored_state` (the
coordinate channels are one lookup in :func:`~actionbind.envs.pickplace.observe.coord_table`). Actions are
(x, y) normalised to [-1, 1] over the workspace, optionally with the pick/place bit.
"""

from __future__ import annotations

import numpy as np
import torch

from actionbind.data.pickplace.store import PickPlaceData, load_pickplace
from actionbind.envs.pickplace import config as C
from actionbind.envs.pickplace.observe import coord_table
from actionbind.errors import ActionbindError


def factored_batch(crops: torch.Tensor, boxes: torch.Tensor, held: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
    """uint8 crops [B, K, 2, 3, n, n], boxes int64 [B, K, 2, 4], held bool [B, K], ``coord_table`` [91, 91, n]
    -> float32 [B, K, 14, n, n] per view [R, G, B, X, Y, -X, -Y], view A then view B.

    The result is built channels-last (a permuted view of [B, K, n, n, 14]), the layout the encoder's convs
    run in, so the encoder needs no transposing copy."""
    rgb = crops.permute(0, 1, 4, 5, 2, 3).float().div_(255.0)  # [B, K, n, n, 2, 3]
    x = table[boxes[..., 1], boxes[..., 3]]                     # [B, K, 2, n] along columns
    y = table[boxes[..., 0], boxes[..., 2]]                     # [B, K, 2, n] along rows
    n = x.shape[-1]
    X = x.transpose(-1, -2)[:, :, None].expand(-1, -1, n, -1, -1)   # [B, K, n, n, 2] varies along columns
    Y = y.transpose(-1, -2)[:, :, :, None].expand(-1, -1, -1, n, -1)  # [B, K, n, n, 2] varies along rows
    xy = torch.stack([X, Y, -X, -Y], -1)                        # [B, K, n, n, 2, 4]
    zero = (boxes[..., 2] <= boxes[..., 0]) | held[..., None]   # [B, K, 2]
    xy = xy.masked_fill(zero[:, :, None, None, :, None], 0.0)
    out = torch.cat([rgb, xy], -1)                              # [B, K, n, n, 2, 7]
    return out.flatten(-2).permute(0, 1, 4, 2, 3)               # [B, K, 14, n, n] channels-last view


def check_fits(model_cfg, channels: int, num_slots: int, source: str) -> None:
    """Raise a one-line error when the states of ``source`` do not fit the factored model config."""
    if channels != model_cfg.in_channels:
        raise ActionbindError(f"{source}: object crops have {channels} channels but model.in_channels is "
                              f"{model_cfg.in_channels}")
    if num_slots != model_cfg.num_slots:
        raise ActionbindError(f"{source}: states hold {num_slots} objects but model.num_slots is {model_cfg.num_slots}")


def action_vectors(xy: np.ndarray, action_type: np.ndarray, type_bit: bool = False) -> np.ndarray:
    """The factored model's action vectors float32 [..., Da]: (x, y) in metres [..., 2] normalised to [-1, 1]
    over the workspace, plus the pick (0) / place (1) bit of ``action_type`` [...] when asked."""
    a = C.normalize_xy(xy)
    if type_bit:
        a = np.concatenate([a, np.asarray(action_type, np.float32)[..., None]], -1)
    return a


class PickPlaceStates:
    """Every state of a pick-and-place file on a device; :meth:`obs` builds model inputs by state index.

    Args:
        data: the loaded file.
        device: where crops, boxes, held flags and positions live.
    """

    def __init__(self, data: PickPlaceData, device: str | torch.device = "cpu"):
        self.data = data
        self.device = torch.device(device)
        self.crops = torch.from_numpy(data["crops"]).to(device)                       # uint8 [S, K, 2, 3, n, n]
        self.boxes = torch.from_numpy(data["boxes"].astype(np.int64)).to(device)      # [S, K, 2, 4]
        self.held = torch.from_numpy(data["held"].astype(bool)).to(device)            # [S, K]
        self.positions = torch.from_numpy(data["positions"]).to(device)               # [S, K, 3] metres
        self.table = torch.from_numpy(np.array(coord_table())).to(device)             # [91, 91, n]
        self.num_slots = self.crops.shape[1]
        self.channels = 7 * self.crops.shape[2]

    def __len__(self) -> int:
        return len(self.crops)

    def obs(self, idx: torch.Tensor) -> torch.Tensor:
        """State indices [B] -> float32 [B, K, 14, 18, 18]."""
        return factored_batch(self.crops[idx], self.boxes[idx], self.held[idx], self.table)


class PickPlaceTransitions:
    """Training samples (s_t, a_t, s_t+1) of a pick-and-place file; same interface as
    :class:`~actionbind.data.datasets.TransitionSet` (``for_training``, ``len``, ``batch``).

    Args:
        data: the loaded file.
        device: where states and actions live.
        action_type_bit: append the pick/place bit to the normalised (x, y).
        max_episodes: keep only the transitions of the first N episodes (None: all).
    """

    def __init__(self, data: PickPlaceData, device: str | torch.device = "cpu", action_type_bit: bool = False,
                 max_episodes: int | None = None):
        keep = np.ones(data.num_transitions, bool) if not max_episodes else data["episode"] < max_episodes
        if not keep.any():
            raise ActionbindError(f"{data.path}: no transitions to train on")
        self.states = PickPlaceStates(data, device)
        self.state = torch.from_numpy(data["state"][keep]).to(device)                 # [N] index of s_t
        acts = action_vectors(data["actions"], data["action_type"], action_type_bit)   # [N, Da]
        self.actions = torch.from_numpy(acts[keep]).to(device)
        self.action_dim = self.actions.shape[-1]
        self.channels = self.states.channels
        self.num_slots = self.states.num_slots

    @classmethod
    def for_training(cls, cfg, device: str | torch.device = "cpu") -> "PickPlaceTransitions":
        """The training transitions of a TrainConfig, checked against its factored model config."""
        data = cls(load_pickplace(cfg.train_data), device, cfg.model.action_type_bit, cfg.max_train_episodes or None)
        check_fits(cfg.model, data.channels, data.num_slots, cfg.train_data)
        return data

    def __len__(self) -> int:
        return len(self.state)

    def batch(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Model inputs (s_t, a_t, s_t+1) of samples [B]: float states [B, K, 14, 18, 18], actions [B, Da]."""
        s = self.state[idx]
        return self.states.obs(s), self.actions[idx], self.states.obs(s + 1)
