"""Where the shipped pong-cswm model loses one-step Hits@1 (docs/reproduction.md, "The Pong one-step gap").

Encodes the first two observations of every test episode, predicts one step, ranks each prediction among all
targets (mask dedup on the RAM), and splits the result by what tells the targets apart: the ball and the
computer's paddle (RAM bytes 49, 50, 54) or only the agent's paddle (byte 51). A linear probe of the agent's
paddle fitted on the target embeddings then says whether the encoder or the transition loses it. Last, over the
steps 1-9 of every episode (where the paddle's previous position is in the RAM), how much of the paddle's move the
action, its velocity in the two stacked frames, and both determine (group means fitted on the training split's RAM),
and how much of each the model's predicted move carries.

    python docs/analysis/pong_one_step.py [data/pong-test.h5] [ROW or RUN_FOLDER] [data/pong-train.h5]
"""

import sys
from collections import defaultdict
from pathlib import Path

import h5py
import numpy as np
import torch

import actionbind
from actionbind.metrics.ranking import positive_ranks, state_index


def r2(pred: np.ndarray, true: np.ndarray) -> float:
    return float(1 - ((pred - true) ** 2).sum() / ((true - true.mean()) ** 2).sum())


def group_mean(keys_fit: np.ndarray, y_fit: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """E[y | key] fitted on (keys_fit, y_fit), read at keys (the overall mean for a key never seen)."""
    sums: dict = defaultdict(lambda: [0.0, 0])
    for k, y in zip(map(tuple, keys_fit), y_fit):
        sums[k][0] += y
        sums[k][1] += 1
    overall = float(y_fit.mean())
    return np.array([sums[k][0] / sums[k][1] if k in sums else overall for k in map(tuple, keys)])


def mlp_probe_r2(z: np.ndarray, y: np.ndarray, fit: np.ndarray, steps: int = 3000, seed: int = 0) -> float:
    """Held-out R² of a two-hidden-layer MLP (256 wide, Adam 1e-3, batches of 256) fitted to predict y from z on
    the rows ``fit`` and read on the others: whether y is in z at all, not only linearly."""
    gen = torch.Generator().manual_seed(seed)
    zt, yt = torch.as_tensor(z, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
    mu, sd, ym, ys = zt[fit].mean(0), zt[fit].std(0) + 1e-6, yt[fit].mean(), yt[fit].std() + 1e-6
    zn, yn, rows = (zt - mu) / sd, (yt - ym) / ys, torch.as_tensor(np.flatnonzero(fit))
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(z.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256),
                              torch.nn.ReLU(), torch.nn.Linear(256, 1))
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    for _ in range(steps):
        idx = rows[torch.randint(len(rows), (256,), generator=gen)]
        loss = (net(zn[idx]).squeeze(-1) - yn[idx]).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred = net(zn[~torch.as_tensor(fit)]).squeeze(-1) * ys + ym
    return r2(pred.numpy(), y[~fit])


def slot_maps(encoder, frames: np.ndarray, first: int = 0, last: int = 10, chunk: int = 500) -> torch.Tensor:
    """The encoder's slot maps of obs_first..obs_last (two stacked frames each) of every episode, without
    gradients: [E, T, K, h * w]."""
    out = []
    with torch.no_grad():
        for t in range(first, last + 1):
            obs = torch.as_tensor(np.concatenate([frames[:, t], frames[:, t + 1]], 1))
            out.append(torch.cat([encoder.extract(obs[i:i + chunk]).flatten(2) for i in range(0, len(obs), chunk)]))
    return torch.stack(out, 1)


def slot_maps_probe(run, frames: np.ndarray, ram: np.ndarray, train_path: str, episodes: int = 3000,
                    steps: int = 4000) -> dict:
    """Held-out MLP R² of the agent paddle's velocity and position from the model's frozen slot maps [K, h, w]
    (what the object MLP embeds), fitted on steps 1..9 of the first ``episodes`` training episodes and read on
    the test steps 1..9: whether the CNN or the embedding drops what the embedding lacks."""
    with h5py.File(train_path) as f:
        fr_fit, ram_fit, act_fit = f["frames"][:episodes], f["ram"][:episodes], f["actions"][:episodes]
    fit_rows, test_rows = moves(ram_fit, act_fit), moves(ram)
    enc = run.model.encoder
    x = np.concatenate([slot_maps(enc, fr, 1, 9).flatten(2).flatten(0, 1).numpy() for fr in (fr_fit, frames)])
    fit = np.arange(len(x)) < len(fit_rows["cur"])
    both = {k: np.concatenate([fit_rows[k], test_rows[k]]) for k in ("prev", "cur")}
    return {"velocity": mlp_probe_r2(x, both["cur"] - both["prev"], fit, steps=steps),
            "position": mlp_probe_r2(x, both["cur"], fit, steps=steps)}


def moves(ram: np.ndarray, actions: np.ndarray | None = None, first: int = 1, last: int = 9) -> dict:
    """Steps first..last of each episode flattened, episode-major: the agent paddle's previous (from step 1 on),
    current and next RAM position and, given ``actions``, the action."""
    y, t = ram[:, :, 51].astype(float), np.arange(first, last + 1)
    rows = {"prev": y[:, np.maximum(t - 1, 0)].ravel(), "cur": y[:, t].ravel(), "next": y[:, t + 1].ravel()}
    if actions is not None:
        rows["act"] = actions[:, t].ravel().astype(float)
    return rows


def move_split(run, frames, actions, ram, train_path: str, probe) -> None:
    with h5py.File(train_path) as f:
        fit = moves(f["ram"][()], f["actions"][()])
    te = moves(ram, actions)
    dy, dy_fit = te["next"] - te["cur"], fit["next"] - fit["cur"]
    keys = {"action": ["act"], "velocity": ["prev", "cur"], "both": ["prev", "cur", "act"]}
    means = {n: group_mean(np.stack([fit[c] for c in k], 1), dy_fit, np.stack([te[c] for c in k], 1))
             for n, k in keys.items()}
    print("agent paddle move (steps 1-9) explained by group means fitted on train, R²: "
          + ", ".join(f"{n} {r2(m, dy):.3f}" for n, m in means.items()))
    hat, zs, preds = [], [], []
    with torch.no_grad():
        for t in range(1, 10):
            obs = np.concatenate([frames[:, t], frames[:, t + 1]], 1)
            a = torch.nn.functional.one_hot(torch.as_tensor(actions[:, t]).long(), 6).float()
            z = run.encode(obs)
            zs.append(z.flatten(1).numpy())
            preds.append(run.step(z, a).flatten(1).numpy())
            hat.append(probe(preds[-1]) - probe(zs[-1]))
    ranks = positive_ranks(zs[1], preds[0], ids=ram[:, 2], dedup="mask")
    print(f"one-step Hits@1 from step 1 (obs_1 -> obs_2, as the ceilings below): {np.mean(ranks == 0):.3f}")
    hat = np.stack(hat, 1).ravel()                                      # [N * 9], episode-major as te
    z = np.stack(zs, 1).reshape(len(hat), -1)
    vel, half = te["cur"] - te["prev"], np.arange(len(hat)) < len(hat) // 2
    fit_half = np.c_[z[half], np.ones(half.sum())]
    w, *_ = np.linalg.lstsq(fit_half, vel[half], rcond=None)
    held = r2(np.c_[z[~half], np.ones((~half).sum())] @ w, vel[~half])
    print(f"agent paddle velocity (current minus previous frame, std {vel.std():.1f}), probes of the start embedding "
          f"fitted on the first half of the episodes, R² on the second: linear {held:.3f}, MLP "
          f"{mlp_probe_r2(z, vel, half):.3f} (the position: MLP {mlp_probe_r2(z, te['cur'], half):.3f})")
    print(f"predicted move: correlation with the true move {np.corrcoef(hat, dy)[0, 1]:.3f}; with the part the "
          + ", ".join(f"{n} determines {np.corrcoef(hat, m)[0, 1]:.3f}" for n, m in means.items()))
    per = [f"{int(a)}: {dy[te['act'] == a].mean():+.1f} / {hat[te['act'] == a].mean():+.1f}" for a in range(6)]
    print("mean move per action, true / predicted (RAM units; RIGHT = 2 moves up): " + ", ".join(per))


def ceilings(ram: np.ndarray, actions: np.ndarray, train_path: str) -> dict[tuple[int, str], float]:
    """One-step Hits@1 of transitions that predict the ball and the computer's paddle exactly and the agent's
    paddle as E[next | key], ranked as the records rank; keyed by (start step, what the paddle is predicted from).
    The group means are fitted on the training split's step 0 for step 0 (whose velocity the warm-start policy
    set) and on its steps 1..9 (random actions) for step 1."""
    out = {}
    with h5py.File(train_path) as f:
        fits = {0: moves(f["ram"][()], f["actions"][()], 0, 0), 1: moves(f["ram"][()], f["actions"][()])}
    y = ram[:, :, 51].astype(float)
    for t, name, cols in ((0, "position and action (no velocity)", ["cur", "act"]),
                          (1, "position and action (no velocity)", ["cur", "act"]),
                          (1, "position, velocity and action", ["prev", "cur", "act"]), (1, "the RAM itself", None)):
        now = {"prev": y[:, max(t - 1, 0)], "cur": y[:, t], "act": actions[:, t].astype(float)}
        fit = fits[t]
        paddle = y[:, t + 1] if cols is None else group_mean(np.stack([fit[c] for c in cols], 1), fit["next"],
                                                             np.stack([now[c] for c in cols], 1))
        exact = 1000.0 * ram[:, t + 1][:, [49, 50, 54]]                 # the ball and computer paddle, exact
        ranks = positive_ranks(np.c_[exact, y[:, t + 1]], np.c_[exact, paddle], ids=ram[:, t + 1], dedup="mask")
        out[t, name] = float(np.mean(ranks == 0))
        print(f"ceiling, step {t} -> {t + 1}, agent paddle predicted from {name}: Hits@1 {out[t, name]:.3f}")
    return out


def frames_show_the_paddle(frames: np.ndarray, ram: np.ndarray, episodes: int = 300) -> float:
    """Correlation of the agent paddle's row in frame t + 1 (centroid of its green pixels, (92, 186, 92) within 60)
    with RAM byte 51 of step t, over frames with the paddle fully on the screen: that both stacked frames show it."""
    f = frames[:episodes].astype(float).transpose(0, 1, 3, 4, 2)          # [E, 12, 50, 50, RGB]
    green = (np.sqrt(((f - [92.0, 186.0, 92.0]) ** 2).sum(-1)) < 60).astype(float)
    cols = np.argsort(green.sum((0, 1, 2)))[-3:]                        # the paddle's columns
    band = green[..., cols].sum(-1)                                     # [E, 12, rows]
    row = (band * np.arange(band.shape[-1])).sum(-1) / np.maximum(band.sum(-1), 1e-9)
    y = ram[:episodes, :, 51].astype(float)                             # [E, 11]: step t is frame t + 1
    keep = (band[:, 1:].sum(-1) > 0) & (y > 50) & (y < 190)
    return float(np.corrcoef(row[:, 1:][keep], y[keep])[0, 1])


def main(path: str = "data/pong-test.h5", row: str = "pong-cswm", train_path: str = "data/pong-train.h5") -> None:
    torch.set_num_threads(1)
    run = actionbind.load_run(row) if Path(row).is_dir() else actionbind.load_pretrained(row)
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
    print(f"the agent paddle's row in frame t + 1 against RAM byte 51 of step t: correlation "
          f"{frames_show_the_paddle(frames, ram):.4f}")
    move_split(run, frames, actions, ram, train_path, probe)
    maps = slot_maps_probe(run, frames, ram, train_path)
    print(f"agent paddle from the frozen slot maps (MLP fitted on 3000 training episodes), R² on test: velocity "
          f"{maps['velocity']:.3f}, position {maps['position']:.3f}")
    ceilings(ram, actions, train_path)


if __name__ == "__main__":
    main(*sys.argv[1:])
