"""Pick-and-place data as model batches: training transitions and demo states, gathered by index tensors.

States stay as stored (uint8 crops [S, 6, 2, 3, 18, 18], boxes, held flags) in one tensor each, on the
training device; a batch gathers them and builds the float model input [B, 6, 14, 18, 18] with
:func:`factored_batch`, the torch twin of :func:`actionbind.envs.pickplace.observe.factored_state` (the
coordinate channels are one lookup in :func:`~actionbind.envs.pickplace.observe.coord_table`). Actions are
(x, y) normalised to [-1, 1] over the workspace (spec §8), optionally with the pick/place bit.
"""

from __future__ import annotations

import numpy as np
import torch

from actionbind.data.pickplace_store import PickPlaceData, load_pickplace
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


def encode_actions(data: PickPlaceData, action_type_bit: bool = False) -> np.ndarray:
    """float32 [N, Da]: normalised (x, y), plus the pick (0) / place (1) bit when asked."""
    a = data.normalized_actions()                               # [N, 2]
    if action_type_bit:
        a = np.concatenate([a, data["action_type"][:, None].astype(np.float32)], 1)
    return a


def normalize_xy(xy: np.ndarray) -> np.ndarray:
    """Metres [..., 2] -> [-1, 1] over the workspace, the same map as ``PickPlaceData.normalized_actions``."""
    (x0, x1), (y0, y1) = C.WORKSPACE
    lo, hi = np.array([x0, y0]), np.array([x1, y1])
    return ((np.asarray(xy) - lo) / (hi - lo) * 2 - 1).astype(np.float32)


class PickPlaceStates:
    """Every state of a pick-and-place file on a device; :meth:`obs` builds model inputs by state index."""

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
    """Training samples (s_t, a_t, s_t+1) of a pick-and-place file; same ``batch`` interface as TransitionSet."""

    def __init__(self, data: PickPlaceData, device: str | torch.device = "cpu", action_type_bit: bool = False,
                 max_episodes: int | None = None):
        keep = np.ones(data.num_transitions, bool) if not max_episodes else data["episode"] < max_episodes
        if not keep.any():
            raise ActionbindError(f"{data.path}: no transitions to train on")
        self.states = PickPlaceStates(data, device)
        self.state = torch.from_numpy(data["state"][keep]).to(device)                 # [N] index of s_t
        self.actions = torch.from_numpy(encode_actions(data, action_type_bit)[keep]).to(device)  # [N, Da]
        self.action_dim = self.actions.shape[-1]
        self.channels = self.states.channels
        self.num_slots = self.states.num_slots

    @classmethod
    def from_file(cls, path, device="cpu", action_type_bit: bool = False, max_episodes: int | None = None):
        return cls(load_pickplace(path), device, action_type_bit, max_episodes)

    def __len__(self) -> int:
        return len(self.state)

    def batch(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        s = self.state[idx]
        return self.states.obs(s), self.actions[idx], self.states.obs(s + 1)
