"""``actionbind report``: the paper's Table 1 and Fig. 1 from result records alone, with figures.

Inputs are records of the results store (:mod:`actionbind.results`); nothing is re-run. Per row (a preset, or
a preset with a tag) the report gives, over its seeds:

* Table 1: mean ± sample std (n seeds) of Hits@1 and MRR at 1/5/10 steps and of slot correlation, beside the
  paper's mean ± std, and per cell whether our mean lies within 1 or 2 of the paper's std of its mean, or
  outside (a std printed as 0 counts as half the printed resolution: 0.05 points, 0.005 for correlation);
* per-seed values, binding accuracy (soft and hard attention), wall and core hours;
* Fig. 1 of pick and place (zero-shot RMSE and Hits@1 against the number of GNN layers, mean and 95% CI);
* figures: training loss per epoch of every seed of a row, each slot's embedding against the position of the
  object assigned to it (first seed), attention argmax against the acted-on object (summed over seeds).
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from actionbind import presets, runs
from actionbind.errors import ActionbindError

RESOLUTION = {"slot_correlation": 0.005}
"""Half the paper's printed resolution, the floor of its std in the comparison (others: 0.05 points)."""
T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042]
"""Student t 0.975 quantiles for 1..30 degrees of freedom (1.96 beyond)."""
README_BEGIN, README_END = "<!-- results:begin -->", "<!-- results:end -->"


def table1_values(evaluation: dict) -> list[float] | None:
    """A grid-world/Atari evaluation as Table 1's columns (percent; slot correlation as is), or None."""
    hz = evaluation.get("horizons")
    if not hz:
        return None
    out = []
    for h, metric in presets.TABLE1_COLUMNS:
        if h == "corr":
            out.append(float(evaluation.get("slot_correlation", float("nan"))))
        else:
            out.append(100 * float(hz[h][metric]) if h in hz else float("nan"))
    return out


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample std (ddof 1; NaN for a single value)."""
    v = np.asarray(values, dtype=np.float64)
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else float("nan")


def ci95(values: Sequence[float]) -> tuple[float, float]:
    """Mean and half-width of the 95% Student-t confidence interval of the mean (NaN for one value)."""
    m, s = mean_std(values)
    n = len(values)
    if n < 2:
        return m, float("nan")
    t = T975[n - 2] if n - 1 <= len(T975) else 1.96
    return m, t * s / math.sqrt(n)


def agreement(ours: float, paper_mean: float, paper_std: float, resolution: float = 0.05) -> str:
    """'1σ' / '2σ' when our mean lies within 1 / 2 paper stds of the paper's mean, else 'out'."""
    if math.isnan(ours):
        return "n/a"
    d = abs(ours - paper_mean) / max(paper_std, resolution)
    return "1σ" if d <= 1 + 1e-9 else "2σ" if d <= 2 + 1e-9 else "out"


def group(records: list[dict]) -> dict[str, list[dict]]:
    rows: dict[str, list[dict]] = {}
    for r in records:
        rows.setdefault(r["row"], []).append(r)
    return rows


def _fmt(v: float, corr: bool) -> str:
    return "-" if math.isnan(v) else (f"{v:.2f}" if corr else f"{v:.1f}")


def _hours(recs: list[dict]) -> tuple[float, float]:
    wall = sum((r.get("train_seconds") or 0) + (r.get("eval_seconds") or 0) for r in recs) / 3600
    core = sum(((r.get("train_seconds") or 0) + (r.get("eval_seconds") or 0))
               * (r.get("metadata", {}).get("torch_threads") or 1) for r in recs) / 3600
    return wall, core


def table1_markdown(rows: dict[str, list[dict]]) -> str:
    """Table 1: our mean ± std (n) beside the paper's, per cell with its agreement mark."""
    head = ["row", "seeds", "1-step H@1", "1-step MRR", "5-step H@1", "5-step MRR", "10-step H@1", "10-step MRR",
            "slot corr."]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row, recs in rows.items():
        vals = [v for v in (table1_values(r["eval"]) for r in recs) if v is not None]
        if not vals:
            continue
        base = recs[0]["preset"]
        paper = presets.PAPER_TABLE1.get(base)
        cells = []
        for c, (col, metric) in enumerate(presets.TABLE1_COLUMNS):
            m, s = mean_std([v[c] for v in vals])
            corr = col == "corr"
            cell = _fmt(m, corr) + ("" if math.isnan(s) else f" ± {_fmt(s, corr)}")
            if paper:
                cell += f" ({agreement(m, *paper[c], RESOLUTION.get(metric, 0.05))})"
            cells.append(cell)
        lines.append(f"| {row} (ours) | {len(vals)} | " + " | ".join(cells) + " |")
        if paper:
            env = base.split("-")[0]
            pc = [f"{_fmt(m, col == 'corr')} ± {_fmt(s, col == 'corr')}"
                  for (col, _), (m, s) in zip(presets.TABLE1_COLUMNS, paper)]
            lines.append(f"| {base} (paper) | {presets.TABLE1_SEEDS.get(env, '?')} | " + " | ".join(pc) + " |")
    return "\n".join(lines)


def per_seed_markdown(rows: dict[str, list[dict]]) -> str:
    head = ["row", "seed", "1-step H@1", "5-step H@1", "10-step H@1", "10-step MRR", "slot corr.", "binding acc.",
            "weight on moved slot", "best epoch (loss)", "train h", "precision / kernels", "git"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row, recs in rows.items():
        for r in recs:
            v = table1_values(r["eval"])
            if v is None:
                continue
            b = r["eval"].get("binding")
            best = min(r["epochs"], key=lambda e: e["loss"]) if r["epochs"] else None
            meta = r.get("metadata", {})
            lines.append("| " + " | ".join([
                row, str(r["seed"]), f"{v[0]:.1f}", f"{v[2]:.1f}", f"{v[4]:.1f}", f"{v[5]:.1f}", f"{v[6]:.2f}",
                f"{100 * b['accuracy']:.1f}" if b else "-", f"{b['mean_weight']:.2f}" if b else "-",
                f"{best['epoch']} ({best['loss']:.2e})" if best else "-", f"{(r.get('train_seconds') or 0) / 3600:.2f}",
                f"{meta.get('precision', '?')} / {meta.get('kernels', '?')}", str(meta.get("git_revision", "?"))[:8],
            ]) + " |")
    return "\n".join(lines)


def binding_markdown(rows: dict[str, list[dict]]) -> str:
    head = ["row", "seeds", "binding accuracy (%)", "mean weight on the moved object's slot", "per seed (%)",
            "slot fit R² (mean over slots)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row, recs in rows.items():
        bs = [(r["seed"], r["eval"]["binding"], r["eval"].get("slot_fit")) for r in recs if r["eval"].get("binding")]
        if not bs:
            continue
        acc = mean_std([100 * b["accuracy"] for _, b, _ in bs])
        w = mean_std([b["mean_weight"] for _, b, _ in bs])
        fits = [float(np.mean(f["r2_assigned"])) for _, _, f in bs if f]
        lines.append(f"| {row} | {len(bs)} | {acc[0]:.1f}" + ("" if math.isnan(acc[1]) else f" ± {acc[1]:.1f}")
                     + f" | {w[0]:.2f}" + ("" if math.isnan(w[1]) else f" ± {w[1]:.2f}") + " | "
                     + ", ".join(f"{s}: {100 * b['accuracy']:.1f}" for s, b, _ in bs) + " | "
                     + (f"{np.mean(fits):.2f}" if fits else "-") + " |")
    return "\n".join(lines) if len(lines) > 2 else ""


def fig1_points(rows: dict[str, list[dict]]) -> dict[str, dict[int, dict]]:
    """Pick-and-place rows as {model: {L: {rmse: [...], hits: [...]}}} from the zero-shot pooled results."""
    out: dict[str, dict[int, dict]] = {}
    for row, recs in rows.items():
        m = re.fullmatch(r"pickplace-(fwm|soft)-l(\d)", recs[0]["preset"])
        if not m:
            continue
        for r in recs:
            zs = r["eval"].get("zero_shot")
            if not zs:
                continue
            rank = next(iter(zs.get("ranking", {}).values()), {})
            pt = out.setdefault(f"{m.group(1)}{'' if row == recs[0]['preset'] else ' ' + row}", {}).setdefault(
                int(m.group(2)), {"rmse": [], "hits": []})
            pt["rmse"].append(zs["position"]["rmse"])
            if "hits@1" in rank:
                pt["hits"].append(100 * rank["hits@1"])
    return out


def fig1_markdown(points: dict[str, dict[int, dict]]) -> str:
    if not points:
        return ""
    lines = ["| model | L | seeds | zero-shot RMSE (cm), mean ± 95% CI | Hits@1 (%), mean ± 95% CI | paper RMSE / Hits@1 |",
             "|---|---|---|---|---|---|"]
    for model, by_l in points.items():
        for L in sorted(by_l):
            p = by_l[L]
            r, h = ci95(p["rmse"]), ci95(p["hits"]) if p["hits"] else (float("nan"), float("nan"))
            key = f"pickplace-{model.split()[0]}-l{L}"
            ref = presets.PAPER_FIG1.get(key)
            ci = lambda x: "" if math.isnan(x[1]) else f" ± {x[1]:.2f}"
            lines.append(f"| {model} | {L} | {len(p['rmse'])} | {r[0]:.2f}{ci(r)} | "
                         + ("-" if math.isnan(h[0]) else f"{h[0]:.1f}{ci(h)}") + " | "
                         + (f"{ref[0]:.2f} / {ref[1]:.1f}" if ref else "-") + " |")
    return "\n".join(lines)


# -- figures --------------------------------------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    runs.atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=90, bbox_inches="tight"))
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
    total = None
    for r in recs:
        b, fit = r["eval"].get("binding"), r["eval"].get("slot_fit")
        if not b or not fit:
            continue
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
    ax.set(xlabel="attention argmax: slot of object", ylabel="acted-on object", title=f"{row} ({len(recs)} seeds)")
    fig.colorbar(im, ax=ax, fraction=0.046)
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


# -- the report -----------------------------------------------------------------------------------------------

def _slug(row: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", row)


def build_report(records: list[dict], figures: Path, link_base: str) -> str:
    """The Markdown report of ``records``; writes its figures into ``figures`` (linked as ``link_base/...``)."""
    if not records:
        raise ActionbindError("no result records found (a finished `actionbind sweep` job writes one)")
    rows = group(records)
    figures.mkdir(parents=True, exist_ok=True)
    wall, core = _hours(records)
    out = ["# Results", "",
           f"Generated by `actionbind report` from {len(records)} records of {len(rows)} rows "
           f"({wall:.1f} wall-clock hours, {core:.1f} core-hours of training and evaluation). Ours: mean ± sample "
           "std over seeds; the paper: mean ± std over its seeds. A cell's mark says whether our mean lies within "
           "1σ or 2σ of the paper's mean (σ the paper's std; a printed 0 counts as half its resolution), or "
           "outside (out). One seed is one sample: with few seeds, a mark says little.", ""]
    t1 = table1_markdown(rows)
    if t1.count("\n") > 1:
        out += ["## Table 1 (grid worlds, Atari)", "", t1, ""]
    b = binding_markdown(rows)
    if b:
        out += ["## Binding accuracy", "",
                "Each slot is assigned to the object whose position it fits best (one-to-one, R² of a linear fit "
                "over every eval frame); binding accuracy is the fraction of eval transitions whose attention "
                "argmax is the acted-on object's slot.", "", b, ""]
    pts = fig1_points(rows)
    if pts:
        plot_fig1(pts, figures / "fig1.png")
        out += ["## Fig. 1 (pick and place, zero-shot tasks)", "", fig1_markdown(pts), "",
                f"![Fig. 1]({link_base}/fig1.png)", ""]
    ps = per_seed_markdown(rows)
    if ps.count("\n") > 1:
        out += ["## Per seed", "", ps, ""]
    out += ["## Figures", ""]
    for row, recs in rows.items():
        if any(r["epochs"] for r in recs):
            plot_losses(row, recs, figures / f"loss-{_slug(row)}.png")
            out.append(f"![{row} loss]({link_base}/loss-{_slug(row)}.png)")
        first = next((r for r in recs if r["eval"].get("sample") and r["eval"].get("slot_fit")), None)
        if first:
            plot_slots(row, first, figures / f"slots-{_slug(row)}.png")
            out.append(f"![{row} slots]({link_base}/slots-{_slug(row)}.png)")
        if any(r["eval"].get("binding") for r in recs):
            plot_attention(row, recs, figures / f"attention-{_slug(row)}.png")
            out.append(f"![{row} attention]({link_base}/attention-{_slug(row)}.png)")
    return "\n".join(out) + "\n"


def update_readme(readme: str | os.PathLike, records: list[dict], report_link: str) -> None:
    """Replace the README's text between the results markers by the generated Table 1 and binding table."""
    path = Path(readme)
    text = path.read_text()
    if README_BEGIN not in text or README_END not in text:
        raise ActionbindError(f"{path} has no {README_BEGIN} ... {README_END} markers to fill")
    rows = group(records)
    body = [f"Generated by `actionbind report` from the records in `results/` (full report: [{report_link}]"
            f"({report_link})).", "", table1_markdown(rows)]
    b = binding_markdown(rows)
    if b:
        body += ["", b]
    pre, rest = text.split(README_BEGIN, 1)
    post = rest.split(README_END, 1)[1]
    runs.atomic_write_text(path, pre + README_BEGIN + "\n" + "\n".join(body) + "\n" + README_END + post)


def write_report(sources: Sequence[str], out: str = "docs/results.md", readme: str = "") -> Path:
    """Build the report of the records under ``sources`` into ``out`` (figures in ``<out stem>/``)."""
    from actionbind.results import load_records

    records = load_records(sources)
    out_path = Path(out)
    if out_path.is_dir():
        raise ActionbindError(f"--out {out} is a folder; name a Markdown file")
    figures = out_path.parent / out_path.stem
    text = build_report(records, figures, out_path.stem)
    runs.atomic_write_text(out_path, text)
    if readme:
        update_readme(readme, records, os.path.relpath(out_path, Path(readme).parent))
    return out_path
