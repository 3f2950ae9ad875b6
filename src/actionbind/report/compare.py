"""Ours against the paper beyond Table 1's cells: 95% confidence intervals of our means, which object each slot
tracks (Atari and the grid worlds), and every record as one CSV line."""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from actionbind import presets
from actionbind.report.tables import ci95, table1_values

HORIZONS = ("1", "5", "10")


def hits_by_horizon(recs: list[dict]) -> dict[str, list[float]]:
    """{horizon: [Hits@1 in % of each seed]} of a row's records."""
    out: dict[str, list[float]] = {h: [] for h in HORIZONS}
    for r in recs:
        hz = r["eval"].get("horizons") or {}
        for h in HORIZONS:
            if "hits@1" in hz.get(h, {}):
                out[h].append(100 * float(hz[h]["hits@1"]))
    return out


def ci_markdown(rows: dict[str, list[dict]]) -> str:
    """Per row and horizon: our Hits@1 mean with the half-width of its 95% Student-t interval over seeds, and
    the paper's mean ± std; ``-`` where one seed gives no interval."""
    head = ["row", "seeds"] + [f"{h}-step H@1: ours, 95% CI / paper" for h in HORIZONS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row, recs in rows.items():
        by_h = hits_by_horizon(recs)
        if not by_h["1"]:
            continue
        paper = presets.PAPER_TABLE1.get(recs[0]["preset"])
        cells = []
        for i, h in enumerate(HORIZONS):
            m, hw = ci95(by_h[h]) if by_h[h] else (math.nan, math.nan)
            ours = "-" if math.isnan(m) else f"{m:.1f}" + ("" if math.isnan(hw) else f" ± {hw:.1f}")
            cells.append(ours + (f" / {paper[2 * i][0]:.1f} ± {paper[2 * i][1]:.1f}" if paper else ""))
        lines.append(f"| {row} | {len(by_h['1'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines) if len(lines) > 2 else ""


def objects_markdown(rows: dict[str, list[dict]]) -> str:
    """Per row whose evaluations name their objects (Atari, from the RAM): each object's R² in its assigned slot,
    per seed, and for attention models the share of transitions whose attention picks the agent's slot."""
    lines = []
    for row, recs in rows.items():
        fits = [(r["seed"], r["eval"]["slot_fit"], r["eval"].get("binding")) for r in recs
                if (r["eval"].get("slot_fit") or {}).get("objects")]
        if not fits:
            continue
        if not lines:
            lines = ["| row | seed | R² of each object in its slot (slot) | attention on the agent's slot (%) |",
                     "|---|---|---|---|"]
        for seed, fit, b in fits:
            cells = ", ".join(f"{n} {r2:.2f} ({k})" for n, r2, k in
                              zip(fit["objects"], fit["r2_assigned"], fit["slot_of_object"]))
            share = f"{100 * b['accuracy']:.1f}" if b else "-"
            lines.append(f"| {row} | {seed} | {cells} | {share} |")
    return "\n".join(lines)


def dedup_markdown(rows: dict[str, list[dict]]) -> str:
    """Rows evaluated under a state-id dedup rule (Atari): mean Hits@1 over seeds under the run's rule and under
    the other one (``dedup_<rule>`` of each horizon), side by side."""
    lines = []
    for row, recs in rows.items():
        with_alt = [r for r in recs
                    if any(k.startswith("dedup_") for k in (r["eval"].get("horizons") or {}).get("1", {}))]
        if not with_alt:
            continue
        alt = next(k for k in with_alt[0]["eval"]["horizons"]["1"] if k.startswith("dedup_"))
        main = with_alt[0]["eval"].get("dedup", "?")
        if not lines:
            lines = ["| row | seeds | rules | " + " | ".join(f"{h}-step H@1" for h in HORIZONS) + " |",
                     "|---|---|---|" + "---|" * len(HORIZONS)]
        cells = []
        for h in HORIZONS:
            a = [100 * r["eval"]["horizons"][h]["hits@1"] for r in with_alt if h in r["eval"]["horizons"]]
            b = [100 * r["eval"]["horizons"][h][alt]["hits@1"] for r in with_alt if h in r["eval"]["horizons"]]
            cells.append(f"{np.mean(a):.1f} / {np.mean(b):.1f}" if a else "-")
        lines.append(f"| {row} | {len(with_alt)} | {main} / {alt[6:]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


CSV_FIELDS = ("row", "preset", "tag", "seed", *(f"{h}_{m}" for h in HORIZONS for m in ("hits@1", "mrr")),
              "slot_correlation", "binding_accuracy", "zero_shot_rmse_cm", "zero_shot_hits@1", "epochs",
              "train_hours", "precision", "kernels", "git_revision", "weights_sha256", "recorded")


def records_csv(records: list[dict]) -> str:
    """Every record as one CSV line of :data:`CSV_FIELDS` (metrics as fractions, empty where not measured)."""
    out = io.StringIO()
    w = csv.DictWriter(out, CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    for r in records:
        ev, meta = r["eval"], r.get("metadata", {})
        line = {"row": r["row"], "preset": r["preset"], "tag": r.get("tag", ""), "seed": r["seed"],
                "epochs": len(r.get("epochs", [])), "train_hours": round((r.get("train_seconds") or 0) / 3600, 4),
                "precision": meta.get("precision", ""), "kernels": meta.get("kernels", ""),
                "git_revision": meta.get("git_revision", ""),
                "weights_sha256": (r.get("weights") or {}).get("sha256", ""),
                "recorded": r.get("recorded", "")}
        if table1_values(ev) is not None:
            for h in HORIZONS:
                for m in ("hits@1", "mrr"):
                    line[f"{h}_{m}"] = ev["horizons"].get(h, {}).get(m, "")
            line["slot_correlation"] = ev.get("slot_correlation", "")
        if ev.get("binding"):
            line["binding_accuracy"] = ev["binding"]["accuracy"]
        zs = ev.get("zero_shot")
        if zs:
            line["zero_shot_rmse_cm"] = zs["position"]["rmse"]
            line["zero_shot_hits@1"] = next(iter(zs.get("ranking", {}).values()), {}).get("hits@1", "")
        w.writerow({k: ("" if isinstance(v, float) and not np.isfinite(v) else v) for k, v in line.items()})
    return out.getvalue()
