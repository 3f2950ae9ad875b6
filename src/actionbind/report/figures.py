"""Figures of results (PNG, written atomically): training losses per seed, slot embeddings against object
positions, attention against the acted-on object, the pick-and-place Fig. 1, and the attention of a factored
model along demos."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from actionbind.atomic import atomic_write
from actionbind.report.tables import ci95


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=90, bbox_inches="tight"))
    _plt().close(fig)


def plot_losses(row: str, recs: list[dict], path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for r in recs:
        ep = [e["epoch"] for e in r["epochs"]]
        ax.plot(ep, [e["loss"] for e in r["epochs"]], lw=1, label=f"seed {r['seed']}")
    ax.set_yscale("log")
    ax.set(xlabel="epoch", ylabel="training loss (selection score)", title=row)
    ax.legend(fontsize=7, ncol=2)
    _save(fig, path)


def plot_fit(row: str, recs: list[dict], path: Path) -> None:
    """The per-epoch one-step fit of every seed that logged it: eval mode (solid), train mode (dashed) and
    predicting no change (dotted), squared latent error on a log scale."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i, r in enumerate(recs):
        eps = [e for e in r["epochs"] if "fit_eval" in e]
        if not eps:
            continue
        x, c = [e["epoch"] for e in eps], f"C{i % 10}"
        ax.plot(x, [e["fit_eval"]["model"] for e in eps], c=c, lw=1, label=f"seed {r['seed']}: eval mode")
        ax.plot(x, [e["fit_train"] for e in eps], c=c, lw=1, ls="--", label=f"seed {r['seed']}: train mode")
        ax.plot(x, [e["fit_eval"]["no_change"] for e in eps], c=c, lw=1, ls=":", label=f"seed {r['seed']}: no change")
    ax.set_yscale("log")
    ax.set(xlabel="epoch", ylabel="one-step squared latent error", title=row)
    ax.legend(fontsize=7, ncol=2)
    _save(fig, path)


def plot_slots(row: str, rec: dict, path: Path) -> None:
    """Each slot's 2-D embedding over sampled eval frames, coloured by the row (top) and column (bottom) of the
    object assigned to the slot."""
    ev = rec["eval"]
    z, pos = np.asarray(ev["sample"]["z"]), np.asarray(ev["sample"]["positions"])  # [S, K, D], [S, J, 2]
    fit = ev["slot_fit"]
    K = z.shape[1]
    plt = _plt()
    fig, axes = plt.subplots(2, K, figsize=(2.3 * K, 4.4), squeeze=False)
    for k in range(K):
        j = fit["object_of_slot"][k]
        for c, name in enumerate(("row", "column")):
            ax = axes[c][k]
            colour = pos[:, j, c] if j >= 0 else "grey"
            ax.scatter(z[:, k, 0], z[:, k, 1] if z.shape[2] > 1 else np.zeros(len(z)), c=colour, s=6, cmap="viridis")
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                r2 = fit["r2"][k][j] if j >= 0 else float("nan")
                ax.set_title(f"slot {k} -> object {j}\nR² {r2:.2f}", fontsize=8)
            if k == 0:
                ax.set_ylabel(f"colour: object {name}", fontsize=8)
    fig.suptitle(f"{row}, seed {rec['seed']}: slot embeddings (eval frames)", fontsize=9)
    _save(fig, path)


def plot_attention(row: str, recs: list[dict], path: Path) -> None:
    """Attention argmax (columns: slots ordered by their assigned object) against the acted-on object (rows),
    row-normalised, summed over seeds."""
    total, n = None, 0
    for r in recs:
        b, fit = r["eval"].get("binding"), r["eval"].get("slot_fit")
        if not b or not fit:
            continue
        n += 1
        conf = np.asarray(b["confusion"], dtype=np.float64)      # [J, K]
        order = list(fit["slot_of_object"]) + [k for k in range(conf.shape[1]) if k not in fit["slot_of_object"]]
        conf = conf[:, order]
        total = conf if total is None else total + conf
    if total is None:
        return
    frac = total / np.maximum(total.sum(1, keepdims=True), 1)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4, 3.5))
    im = ax.imshow(frac, vmin=0, vmax=1, cmap="viridis")
    for (i, j), v in np.ndenumerate(frac):
        ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=7, color="w" if v < 0.5 else "k")
    seeds = f"{n} seed" + ("" if n == 1 else "s")                 # the seeds summed, not all given
    ax.set(xlabel="attention argmax: slot of object", ylabel="acted-on object", title=f"{row} ({seeds})")
    fig.colorbar(im, ax=ax, fraction=0.046)
    _save(fig, path)


def plot_table1(rows: dict[str, list[dict]], path: Path) -> None:
    """Our Hits@1 (mean, 95% CI over seeds; one seed as a bare point) beside the paper's mean ± std, per row of
    Table 1 and horizon."""
    from actionbind import presets
    from actionbind.report.compare import HORIZONS, hits_by_horizon

    names = [r for r, recs in rows.items() if recs[0]["preset"] in presets.PAPER_TABLE1 and hits_by_horizon(recs)["1"]]
    if not names:
        return
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(13, 0.36 * len(names) + 1.4), sharey=True)
    y = np.arange(len(names))
    for i, (ax, h) in enumerate(zip(axes, HORIZONS)):
        for j, row in enumerate(names):
            m, hw = ci95(hits_by_horizon(rows[row])[h])
            pm, ps = presets.PAPER_TABLE1[rows[row][0]["preset"]][2 * i]
            ax.errorbar(pm, j + 0.15, xerr=ps, fmt="s", c="grey", ms=4, capsize=2, label="paper: mean ± std")
            ax.errorbar(m, j - 0.15, xerr=0 if math.isnan(hw) else hw, fmt="o", c="C0", ms=4, capsize=2,
                        label="ours: mean, 95% CI")
        ax.set(xlabel=f"{h}-step Hits@1 (%)", xlim=(-2, 102))
        ax.grid(axis="x", lw=0.3)
    axes[0].set_yticks(y, [f"{r} ({len(rows[r])})" for r in names], fontsize=7)
    axes[0].invert_yaxis()
    handles, labels = axes[0].get_legend_handles_labels()
    axes[-1].legend(handles[:2], labels[:2], fontsize=7, loc="lower left")
    fig.suptitle("Table 1: ours (seeds in brackets) against the paper", fontsize=9)
    _save(fig, path)


def plot_fig1(points: dict[str, dict[int, dict]], path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    for model, by_l in points.items():
        Ls = sorted(by_l)
        for ax, key in zip(axes, ("rmse", "hits")):
            stats = [ci95(by_l[L][key]) if by_l[L][key] else (np.nan, np.nan) for L in Ls]
            ax.errorbar(Ls, [s[0] for s in stats], yerr=[0 if math.isnan(s[1]) else s[1] for s in stats],
                        marker="o", capsize=3, label=model)
    for ax, ylabel in zip(axes, ("zero-shot position RMSE (cm)", "action ranking Hits@1 (%)")):
        ax.set(xlabel="GNN layers L", ylabel=ylabel, xticks=[1, 2, 3, 4])
        ax.legend(fontsize=8)
    _save(fig, path)


def plot_demo_attention(path: Path, arrays: dict, task: str, demos: int) -> None:
    """Heat maps of alpha (encoded states) per step and cube for the first ``demos`` demos."""
    from actionbind.envs.pickplace import config as C

    plt = _plt()

    n = max(1, min(demos, len(arrays["length"])))
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.6), squeeze=False)
    for i, ax in enumerate(axes[0]):
        T = int(arrays["length"][i])
        im = ax.imshow(arrays["alpha_encoded"][i, :T], vmin=0, vmax=1, cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(C.COLOR_NAMES)), [c[:3] for c in C.COLOR_NAMES], fontsize=7)
        labels = [f"{'pick' if arrays['action_type'][i, t] == 0 else 'place'} {arrays['cube'][i, t]}" for t in range(T)]
        ax.set_yticks(range(T), labels, fontsize=7)
        ax.set_title(f"{task} demo {i}", fontsize=8)
    fig.colorbar(im, ax=axes[0].tolist(), fraction=0.03, label="alpha")
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    plt.close(fig)
