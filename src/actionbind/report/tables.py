"""Tables of results: plain-text tables of one or a few evaluations (printed by ``train`` and ``eval``) and the
Markdown tables of ``actionbind report`` (Table 1 beside the paper, binding accuracy, Fig. 1, per seed)."""

from __future__ import annotations

import math
import re
from typing import Sequence

import numpy as np

from actionbind import presets
from actionbind.kinds import spec_for
from actionbind.metrics.binding import TRACKED_R2, tracked_accuracy
from actionbind.presets import PAPER_FIG1

RESOLUTION = {"slot_correlation": 0.005}
"""Half the paper's printed resolution, the floor of its std in the comparison (others: 0.05 points)."""


def format_table(rows: dict[str, dict], horizons: Sequence[int] = (1, 5, 10)) -> str:
    """A plain-text table of Hits@1 / MRR (in %) per horizon and slot correlation, one row per result."""
    head = ["model"] + [f"{h}-step {m}" for h in horizons for m in ("H@1", "MRR")] + ["slot corr."]
    lines = [head]
    for name, r in rows.items():
        cells = [name]
        for h in horizons:
            hr = r["horizons"].get(str(h), {})
            cells += [f"{100 * hr['hits@1']:.1f}" if hr else "-", f"{100 * hr['mrr']:.1f}" if hr else "-"]
        sc = r.get("slot_correlation")
        cells.append("-" if sc is None else f"{sc:.2f}")
        lines.append(cells)
    widths = [max(len(row[i]) for row in lines) for i in range(len(head))]
    fmt = lambda row: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths)))
    return "\n".join([fmt(lines[0]), "  ".join("-" * w for w in widths)] + [fmt(r) for r in lines[1:]])


def closer(ranking: dict) -> str:
    """`` closer N%``: the mean share of copies nearer than the true sequence (50% when it is like a random
    candidate; :func:`actionbind.metrics.ranking.rank_diagnostics`), and `` moves-most N%``: the share of demos
    whose true sequence's rollout moves the farthest from E(s_0) of all its copies
    (:func:`actionbind.metrics.ranking.motion_diagnostics`); nothing for older results."""
    d, m = ranking.get("diagnostics") or {}, ranking.get("motion") or {}
    out = f" closer {100 * d['negatives_closer']:.0f}%" if "negatives_closer" in d else ""
    if "positive_moves_most" in m:   # where the true sequence's rollout moves the most
        out += f" moves-most {100 * m['positive_moves_most']:.0f}%"
    return out


def format_fwm(name: str, result: dict, preset: str = "") -> str:
    """Per task: position RMSE (cm; headline, encoded states) and Hits@1 / MRR (%) per eps, with the share of
    perturbed copies nearer than the true sequence; the paper's Fig. 1."""
    lines = [f"{name}  (RMSE cm: rollout t = 0..T / encoded states; ranking: Hits@1, MRR, copies closer than the "
             "true sequence, in %)",
             f"  {'task':26s} {'RMSE':>8s} {'encoded':>8s}  ranking"]
    rows = dict(result["tasks"])
    if "zero_shot" in result:
        rows["zero-shot (pooled)"] = result["zero_shot"]
    for task, r in rows.items():
        p = r["position"]
        rk = "  ".join(f"{k}: H@1 {100 * v['hits@1']:.1f} MRR {100 * v['mrr']:.1f}" + closer(v)
                       for k, v in r.get("ranking", {}).items() if "hits@1" in v)
        lines.append(f"  {task:26s} {p['rmse']:8.2f} {p['rmse_encoded']:8.2f}  {rk}")
    chk = result.get("one_step_train") or {}
    if chk:
        lines.append(f"  one-step fit on {chk['transitions']} training transitions (eval mode): squared latent error "
                     f"{chk['model_sq_error']:.4f} vs {chk['no_change_sq_error']:.4f} for no change")
    if preset in PAPER_FIG1:
        rmse, hits = PAPER_FIG1[preset]
        lines.append(f"  {'paper (Fig. 1, zero-shot)':26s} {rmse:8.2f} {'-':>8s}  H@1 {hits:.1f}")
    return "\n".join(lines)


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
    from scipy.stats import t

    m, s = mean_std(values)
    n = len(values)
    if n < 2:
        return m, float("nan")
    return m, float(t.ppf(0.975, n - 1)) * s / math.sqrt(n)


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


def hours(recs: list[dict]) -> tuple[float, float]:
    """Wall-clock hours and core-hours of training and evaluation over ``recs``.

    Core-hours are the recorded CPU time where a record has it (``train_cpu_seconds``, ``eval_cpu_seconds``),
    else its wall time times its torch threads (which counts pauses and waits as busy cores).
    """
    wall = core = 0.0
    for r in recs:
        threads = r.get("metadata", {}).get("torch_threads") or 1
        for part in ("train", "eval"):
            w, cpu = r.get(f"{part}_seconds") or 0.0, r.get(f"{part}_cpu_seconds")
            wall += w
            core += cpu if cpu is not None else w * threads
    return wall / 3600, core / 3600


def table1_markdown(rows: dict[str, list[dict]]) -> str:
    """Table 1: our mean ± std (n) beside the paper's, per cell with its agreement mark; the paper's row once,
    after our rows of its preset (the default and its tagged variants)."""
    head = ["row", "seeds", "1-step H@1", "1-step MRR", "5-step H@1", "5-step MRR", "10-step H@1", "10-step MRR",
            "slot corr."]
    ours: dict[str, list[str]] = {}                   # preset -> our lines of its rows, in the rows' order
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
        ours.setdefault(base, []).append(f"| {row} (ours) | {len(vals)} | " + " | ".join(cells) + " |")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for base, own in ours.items():
        lines += own
        if paper := presets.PAPER_TABLE1.get(base):
            pc = [f"{_fmt(m, col == 'corr')} ± {_fmt(s, col == 'corr')}"
                  for (col, _), (m, s) in zip(presets.TABLE1_COLUMNS, paper)]
            seeds = presets.TABLE1_SEEDS.get(base.split("-")[0], "?")
            lines.append(f"| {base} (paper) | {seeds} | " + " | ".join(pc) + " |")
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


def unseen_markdown(rows: dict[str, list[dict]]) -> str:
    """Per seed, Hits@1 / MRR (%) over all eval queries and over only those the train split does not hold
    verbatim (records whose evaluation scored them: ``eval_unseen``), with how many queries that leaves."""
    head = ["row", "seed"] + [f"{h}-step {what}" for h in ("1", "5", "10")
                              for what in ("H@1 all / unseen", "MRR all / unseen", "unseen queries")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row, recs in rows.items():
        for r in recs:
            hz = r["eval"].get("horizons") or {}
            if not any("unseen" in v for v in hz.values()):
                continue
            cells = [row, str(r["seed"])]
            for h in ("1", "5", "10"):
                res, un = hz.get(h, {}), hz.get(h, {}).get("unseen", {})
                for m in ("hits@1", "mrr"):
                    both = [f"{100 * d[m]:.1f}" if m in d else "-" for d in (res, un)]
                    cells.append(" / ".join(both))
                cells.append(f"{un['queries']} of {r['eval'].get('episodes', '?')}" if un else "-")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) if len(lines) > 2 else ""


def record_tracked_accuracy(binding: dict, fit: dict | None) -> float:
    """A record's bound-and-tracked accuracy at ``TRACKED_R2``, from its stored confusion matrix and slot fit
    (so older records get it too, and every row uses the threshold the table names); NaN without a slot fit."""
    if not fit:
        return float("nan")
    return tracked_accuracy(binding["confusion"], fit["slot_of_object"], fit["r2_assigned"])


def plus_minus(pair: tuple[float, float], spec: str) -> str:
    """``m ± s`` formatted with ``spec``; ``m`` alone when the spread is NaN (one seed)."""
    m, s = pair
    return f"{m:{spec}}" + ("" if math.isnan(s) else f" ± {s:{spec}}")


def binding_markdown(rows: dict[str, list[dict]]) -> str:
    head = ["row", "seeds", "binding accuracy (%)", f"bound and tracked, R² ≥ {TRACKED_R2:g} (%)",
            "mean weight on the moved object's slot", "per seed: binding / tracked (%)",
            "slot fit R² (mean over slots)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row, recs in rows.items():
        bs = [(r["seed"], r["eval"]["binding"], r["eval"].get("slot_fit")) for r in recs if r["eval"].get("binding")]
        if not bs:
            continue
        tr = [100 * record_tracked_accuracy(b, f) for _, b, f in bs]
        acc = mean_std([100 * b["accuracy"] for _, b, _ in bs])
        w = mean_std([b["mean_weight"] for _, b, _ in bs])
        fits = [float(np.mean(f["r2_assigned"])) for _, _, f in bs if f]
        lines.append(f"| {row} | {len(bs)} | {plus_minus(acc, '.1f')} | "
                     + (plus_minus(mean_std(tr), ".1f") if not any(math.isnan(t) for t in tr) else "-")
                     + f" | {plus_minus(w, '.2f')} | "
                     + ", ".join(f"{s}: {100 * b['accuracy']:.1f} / {t:.1f}" for (s, b, _), t in zip(bs, tr)) + " | "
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
    lines = ["| model | L | seeds | zero-shot RMSE (cm), mean ± 95% CI | Hits@1 (%), mean ± 95% CI "
             "| paper RMSE / Hits@1 |", "|---|---|---|---|---|---|"]
    for model, by_l in points.items():
        for L in sorted(by_l):
            p = by_l[L]
            r, h = ci95(p["rmse"]), ci95(p["hits"]) if p["hits"] else (float("nan"), float("nan"))
            key = f"pickplace-{model.split()[0]}-l{L}"
            ref = presets.PAPER_FIG1.get(key)
            lines.append(f"| {model} | {L} | {len(p['rmse'])} | {plus_minus(r, '.2f')} | "
                         + ("-" if math.isnan(h[0])
                            else f"{h[0]:.1f}" + ("" if math.isnan(h[1]) else f" ± {h[1]:.2f}"))
                         + " | "
                         + (f"{ref[0]:.2f} / {ref[1]:.1f}" if ref else "-") + " |")
    return "\n".join(lines)


def format_eval(name: str, result: dict, preset: str = "") -> str:
    """A grid-world/Atari evaluation as a plain-text table, with the paper's Table 1 row when the preset has one."""
    rows = {name: result}
    unseen = {h: r["unseen"] for h, r in result["horizons"].items() if "hits@1" in r.get("unseen", {})}
    if unseen:
        rows[f"{name}, queries unseen in train"] = {"horizons": unseen}
    also = {h: r[k] for h, r in result["horizons"].items() for k in r if k.startswith("dedup_")}
    if also:
        rule = next(k for r in result["horizons"].values() for k in r if k.startswith("dedup_"))[6:]
        rows[f"{name}, dedup {rule}"] = {"horizons": also}
    paper = presets.paper_row(preset) if preset else None
    if paper:
        rows[f"paper: {presets.paper_preset(preset)}"] = paper
    return "\n".join([format_table(rows, [int(h) for h in result["horizons"]]), *binding_lines(result)])


def binding_lines(result: dict) -> list[str]:
    """The slot fit and binding of an evaluation in words: each object's R² in its assigned slot and where the
    attention goes (nothing where the data locate no object)."""
    fit, b = result.get("slot_fit"), result.get("binding")
    if not fit:
        return []
    names = fit.get("objects") or [f"object {j}" for j in range(len(fit["slot_of_object"]))]
    cells = [f"{n} {r2:.2f} (slot {k})" for n, r2, k in zip(names, fit["r2_assigned"], fit["slot_of_object"])]
    out = ["slot fit, R² of each object's position in its assigned slot: " + ", ".join(cells)]
    if b:
        moved = "the agent's slot" if names[0].startswith("agent") else "the moved object's slot"
        out.append(f"binding: attention argmax on {moved} in {100 * b['accuracy']:.1f}% of transitions "
                   f"(mean weight {b['mean_weight']:.2f})")
    return out


def format_result(name: str, result: dict, preset: str, kind: str) -> str:
    """The printed summary of an evaluation of a run of model ``kind`` (its spec's ``format_result``:
    :func:`format_eval`, :func:`format_fwm`)."""
    return spec_for(kind).load("format_result")(name, result, preset)
