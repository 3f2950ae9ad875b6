"""Where the shipped pong-cswm model loses one-step Hits@1 (docs/reproduction.md, "The Pong one-step gap").

Encodes the first two observations of every test episode, predicts one step, ranks each prediction among all
targets (mask dedup on the RAM), and splits the result by what tells the targets apart: the ball and the
computer's paddle (RAM bytes 49, 50, 54) or only the agent's paddle (byte 51). A linear probe of the agent's
paddle fitted on the target embeddings then says whether the encoder or the transition loses it.

    python docs/analysis/pong_one_step.py [data/pong-test.h5] [ROW]
"""

import sys

import h5py
import numpy as np
import torch

import actionbind
from actionbind.metrics.ranking import positive_ranks, state_index


def r2(pred: np.ndarray, true: np.ndarray) -> float:
    return float(1 - ((pred - true) ** 2).sum() / ((true - true.mean()) ** 2).sum())


def main(path: str = "data/pong-test.h5", row: str = "pong-cswm") -> None:
    torch.set_num_threads(1)
    run = actionbind.load_pretrained(row)
    with h5py.File(path) as f:
        frames, actions, ram = f["frames"][()], f["actions"][()], f["ram"][()]
    obs0 = np.concatenate([frames[:, 0], frames[:, 1]], 1)             # [N, 6, 50, 50]: two frames stacked
    obs1 = np.concatenate([frames[:, 1], frames[:, 2]], 1)
    with torch.no_grad():
        z0, z1 = run.encode(obs0), run.encode(obs1)
        pred = run.step(z0, torch.nn.functional.one_hot(torch.as_tensor(actions[:, 0]).long(), 6).float())
    ids = ram[:, 1]
    ranks = positive_ranks(z1.numpy(), pred.numpy(), ids=ids, dedup="mask")
    part = state_index(ids[:, [49, 50, 54]])
    _, inv, cnt = np.unique(part, return_inverse=True, return_counts=True)
    shared = cnt[inv] > 1
    print(f"one-step Hits@1 {np.mean(ranks == 0):.3f} over {len(ranks)} targets")
    print(f"targets whose ball and computer paddle another target shares: {shared.mean():.3f}; Hits@1 among them "
          f"{np.mean(ranks[shared] == 0):.3f}, among the rest {np.mean(ranks[~shared] == 0):.3f}")
    zt, zp = z1.flatten(1).numpy(), pred.flatten(1).numpy()
    best = ((zp[:, None] - zt[None]) ** 2).sum(-1).argmin(1)
    wrong = best != np.arange(len(best))
    same = part[best] == part
    gap = np.abs(ram[best, 1, 51].astype(int) - ram[:, 1, 51].astype(int))
    print(f"wrong top-1 {wrong.mean():.3f}; of those, same ball and computer paddle {same[wrong].mean():.3f}, "
          f"agent paddle apart by a median of {np.median(gap[wrong & same]):.0f} RAM units")
    y0, y1 = ram[:, 0, 51].astype(float), ram[:, 1, 51].astype(float)
    ones = np.ones((len(y1), 1))
    w, *_ = np.linalg.lstsq(np.c_[zt, ones], y1, rcond=None)           # the probe, fitted on the targets
    probe = lambda z: np.c_[z, ones] @ w                                # noqa: E731
    z0n = z0.flatten(1).numpy()
    print(f"agent paddle R² of the probe: target embedding {r2(probe(zt), y1):.3f}, start embedding "
          f"{r2(probe(z0n), y0):.3f}, predicted embedding {r2(probe(zp), y1):.3f}")
    dy, dy_hat = y1 - y0, probe(zp) - probe(z0n)
    print(f"agent paddle one-step change: std {dy.std():.1f} RAM units (median |change| {np.median(np.abs(dy)):.0f}); "
          f"correlation of the predicted change with it {np.corrcoef(dy, dy_hat)[0, 1]:.3f}")


if __name__ == "__main__":
    main(*sys.argv[1:])
