"""Can the contrastive objective put the Pong paddle's velocity into the slot embedding at all? (docs/protocol.md §A3)

The shipped ``pong-cswm`` CNN keeps the velocity in its slot maps (``pong_one_step.py``: an MLP reads it from the
frozen maps with R² 0.97) while its 4-d embedding drops it. This script freezes that CNN (eval mode), computes the
maps of every training and test observation once, and trains a fresh object MLP and transition from the preset's
initialisation with the preset's loss (slot-mean hinge, Adam 5e-4, batch 1024) on those maps, in fp32 or under bf16
autocast, then reports the one-step Hits@1 on test (mask dedup) and held-out MLP probes of the paddle's velocity and
position in the new embedding. Time on 2 cores: about 6 minutes of maps, then 1-3 minutes an epoch.

    python docs/analysis/pong_frozen_maps.py fp32|bf16 EPOCHS [data/pong-train.h5] [data/pong-test.h5]
"""

import sys
import time
from contextlib import nullcontext
from pathlib import Path

import h5py
import numpy as np
import torch

import actionbind
from actionbind.metrics.ranking import positive_ranks
from actionbind.models import build_model
from actionbind.models.loss import contrastive_loss

sys.path.insert(0, str(Path(__file__).parent))
import pong_one_step as m  # noqa: E402


class OnMaps(torch.nn.Module):
    """A world model that takes slot maps [B, K, h*w] as its observations (its CNN already applied)."""

    def __init__(self, wm):
        super().__init__()
        self.wm = wm

    def encode(self, x):
        return self.wm.encoder.embed(x)

    def positive_energy(self, *a):
        return self.wm.positive_energy(*a)


def slot_maps(cnn, path: str):
    """The frozen CNN's maps of obs_0..obs_10 of every episode [E, 11, K, h*w], the actions and the RAM."""
    with h5py.File(path) as f:
        fr, act, ram = f["frames"][()], f["actions"][()], f["ram"][()]
    return m.slot_maps(cnn, fr, chunk=1000), torch.as_tensor(act), ram


def main(precision: str, epochs: str, train: str = "data/pong-train.h5", test: str = "data/pong-test.h5") -> None:
    torch.set_num_threads(1)
    run = actionbind.load_pretrained("pong-cswm")
    cnn = run.model.encoder
    t0 = time.time()
    mtr, atr, _ = slot_maps(cnn, train)
    mte, ate, rte = slot_maps(cnn, test)
    print(f"maps {tuple(mtr.shape)} {time.time() - t0:.0f}s", flush=True)
    torch.manual_seed(0)
    wm = build_model(run.config.model).train()
    mm = OnMaps(wm)
    opt = torch.optim.Adam([p for n, p in wm.named_parameters() if not n.startswith("encoder.cnn")], 5e-4)
    K, hw = mtr.shape[2:]
    obs, nxt = mtr[:, :10].reshape(-1, K, hw), mtr[:, 1:].reshape(-1, K, hw)
    act = torch.nn.functional.one_hot(atr.reshape(-1).long(), 6).float()
    gen = torch.Generator().manual_seed(0)
    ctx = (lambda: torch.autocast("cpu", torch.bfloat16)) if precision == "bf16" else nullcontext
    for ep in range(int(epochs)):
        order, t1 = torch.randperm(len(obs), generator=gen), time.time()
        for i in range(0, len(obs) - 1023, 1024):
            idx, perm = order[i:i + 1024], torch.randperm(1024, generator=gen)
            with ctx():
                loss, _ = contrastive_loss(mm, obs[idx], act[idx], nxt[idx], perm, mode="slot_mean")
            opt.zero_grad()
            loss.backward()
            opt.step()
        print(f"epoch {ep} loss {loss.item():.4f} {time.time() - t1:.0f}s", flush=True)
    wm.eval()
    with torch.no_grad():
        z = [mm.encode(mte[:, t]) for t in range(11)]
        pred = wm.step(z[0], torch.nn.functional.one_hot(ate[:, 0].long(), 6).float())
    ranks = positive_ranks(z[1].numpy(), pred.numpy(), ids=rte[:, 1], dedup="mask")
    zz = torch.stack(z[1:10], 1).reshape(-1, z[0].shape[1] * z[0].shape[2]).numpy()
    te = m.moves(rte, ate.numpy())
    vel, half = te["cur"] - te["prev"], np.arange(len(te["cur"])) < len(te["cur"]) // 2
    print(f"{precision} {epochs} epochs: one-step H@1 {np.mean(ranks == 0):.3f}; velocity MLP R² "
          f"{m.mlp_probe_r2(zz, vel, half):.3f}, position MLP R² {m.mlp_probe_r2(zz, te['cur'], half):.3f}")


if __name__ == "__main__":
    main(*sys.argv[1:])
