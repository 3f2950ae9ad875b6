"""`actionbind report`: Table 1 from records, agreement marks, confidence intervals, figures, the README."""

import math

import numpy as np
import pytest

from actionbind import presets, report, results
from actionbind.report import figures, tables
from actionbind.errors import ActionbindError


def fake_record(row, seed, h1, corr=0.05, preset=None, binding=None, loss0=1.0):
    hz = {h: {"hits@1": h1 / 100, "mrr": min(1.0, (h1 + 1) / 100)} for h in ("1", "5", "10")}
    ev = {"horizons": hz, "slot_correlation": corr, "seconds": 30.0}
    if binding is not None:
        ev["binding"] = {"accuracy": binding, "mean_weight": binding, "confusion": [[3, 1], [0, 4]]}
        ev["slot_fit"] = {"object_of_slot": [1, 0], "slot_of_object": [1, 0], "r2_assigned": [0.9, 1.0],
                          "r2": [[0.1, 1.0], [0.9, 0.0]]}
        ev["sample"] = {"z": np.random.default_rng(seed).normal(size=(8, 2, 2)).tolist(),
                        "positions": np.zeros((8, 2, 2)).tolist()}
    return {"format": results.FORMAT, "format_version": 1, "row": row, "preset": preset or row, "seed": seed,
            "tag": "", "overrides": [], "config": {}, "metadata": {"torch_threads": 2, "precision": "fp32"},
            "epochs": [{"epoch": e, "loss": loss0 / (e + 1), "seconds": 60.0} for e in range(3)], "eval": ev,
            "run": f"{row}__seed{seed}", "train_seconds": 180.0, "eval_seconds": 30.0}


def test_hours_take_cpu_time_where_recorded_else_wall_times_threads():
    old = fake_record("shapes-hard", 0, 99.0)                 # 210 s wall, 2 threads, no CPU time
    new = {**fake_record("shapes-hard", 1, 99.0), "train_cpu_seconds": 100.0, "eval_cpu_seconds": 8.0}
    wall, core = tables.hours([old, new])
    assert wall == pytest.approx(420 / 3600) and core == pytest.approx((210 * 2 + 108) / 3600)


@pytest.mark.parametrize("ours,mean,std,mark", [(98.7, 98.7, 5.3, "1σ"), (93.4, 98.7, 5.3, "1σ"),
                                                (93.3, 98.7, 5.3, "2σ"), (88.0, 98.7, 5.3, "out"),
                                                (1.0, 1.0, 0.0, "1σ"), (0.99, 1.0, 0.0, "2σ"),
                                                (0.98, 1.0, 0.0, "out"), (float("nan"), 1.0, 0.1, "n/a")])
def test_agreement(ours, mean, std, mark):
    res = 0.005 if mean == 1.0 else 0.05
    assert tables.agreement(ours, mean, std, res) == mark


def test_ci95_against_the_t_table():
    v = [1.0, 2.0, 3.0, 4.0]
    m, hw = tables.ci95(v)
    assert m == 2.5 and hw == pytest.approx(3.182 * np.std(v, ddof=1) / 2, rel=1e-3)
    assert math.isnan(tables.ci95([1.0])[1])
    # past 30 degrees of freedom the quantile keeps falling towards 1.96 (t(0.975, 40) = 2.021, not 1.96)
    v = np.arange(41.0)
    assert tables.ci95(v)[1] == pytest.approx(2.021 * np.std(v, ddof=1) / math.sqrt(41), rel=1e-3)


def test_table1_cells_and_paper_row(tmp_path):
    recs = [fake_record("shapes-hard", s, h1) for s, h1 in enumerate([100.0, 96.0, 98.0])]
    for r in recs:
        results.write_record(tmp_path / "res", r)
    loaded = results.load_records([tmp_path / "res"])
    assert [r["seed"] for r in loaded] == [0, 1, 2]
    md = tables.table1_markdown(tables.group(loaded))
    ours, paper = md.splitlines()[2], md.splitlines()[3]
    assert ours.startswith("| shapes-hard (ours) | 3 | 98.0 ± 2.0 (1σ)")
    assert paper.startswith("| shapes-hard (paper) | 20 | 98.7 ± 5.3 | 99.1 ± 3.6")
    assert "0.05 ± 0.00 (1σ)" in ours          # slot correlation 0.05 vs 0.08 ± 0.08


def test_table1_writes_the_paper_row_once_after_a_preset_and_its_tagged_rows():
    rows = {"pong-cswm": [fake_record("pong-cswm", 0, 55.0)],
            "pong-cswm+per-slot": [fake_record("pong-cswm+per-slot", 0, 45.0, preset="pong-cswm")],
            "pong-hard": [fake_record("pong-hard", 0, 78.0)]}
    names = [line.split(" | ")[0][2:] for line in tables.table1_markdown(rows).splitlines()[2:]]
    assert names == ["pong-cswm (ours)", "pong-cswm+per-slot (ours)", "pong-cswm (paper)", "pong-hard (ours)",
                     "pong-hard (paper)"]


def test_report_writes_tables_figures_and_readme(tmp_path):
    store = tmp_path / "res"
    for s in range(2):
        results.write_record(store, fake_record("shapes-hard", s, 99.0, binding=0.9 + s / 20))
        results.write_record(store, fake_record("shapes-cswm", s, 28.0, corr=1.0))
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{report.README_BEGIN}\nold\n{report.README_END}\ntail\n")
    out = report.write_report([str(store)], str(tmp_path / "docs/results.md"), str(readme))
    text = out.read_text()
    assert "## Table 1" in text and "## Binding accuracy" in text and "92.5 ± 3.5" in text
    assert "bound and tracked, R² ≥ 0.5" in text and "0: 90.0 / 12.5, 1: 95.0 / 12.5" in text   # from the confusion
    for name in ("loss-shapes-hard", "loss-shapes-cswm", "slots-shapes-hard", "attention-shapes-hard"):
        assert (tmp_path / "docs/results" / f"{name}.png").stat().st_size > 1000
        assert f"results/{name}.png" in text
    r = readme.read_text()
    assert r.startswith("intro\n") and r.endswith("tail\n") and "old" not in r
    assert "| shapes-cswm (ours) | 2 | 28.0" in r
    # the Table 1 figure, the 95% intervals and one CSV line per record
    assert (tmp_path / "docs/results/table1.png").stat().st_size > 1000 and "results/table1.png" in text
    assert "| shapes-cswm | 2 | 28.0 ± 0.0 / 28.7 ± 2.6 |" in text
    import csv
    lines = list(csv.DictReader((tmp_path / "docs/results.csv").open()))
    assert [(l["row"], l["seed"]) for l in lines] == [("shapes-cswm", "0"), ("shapes-cswm", "1"), ("shapes-hard", "0"),
                                                       ("shapes-hard", "1")]
    assert float(lines[2]["1_hits@1"]) == 0.99 and float(lines[3]["binding_accuracy"]) == pytest.approx(0.95)
    assert lines[0]["binding_accuracy"] == "" and lines[0]["precision"] == "fp32"


def test_atari_objects_table_names_each_objects_slot(tmp_path):
    rec = fake_record("pong-hard", 0, 90.0, binding=0.8)
    rec["eval"]["slot_fit"].update(objects=["agent paddle", "ball"], r2_assigned=[0.97, 0.41])
    rec["eval"]["dedup"] = "mask"
    for h in ("1", "5", "10"):
        rec["eval"]["horizons"][h]["dedup_rank1"] = {"hits@1": 0.925, "mrr": 0.95}
    plain = fake_record("shapes-hard", 0, 99.0, binding=0.9)                   # grid worlds: objects not named
    text = report.build_report([rec, plain], tmp_path / "figs", "figs")
    assert "## What the slots track (Atari)" in text
    assert "| pong-hard | 0 | agent paddle 0.97 (1), ball 0.41 (0) | 80.0 |" in text
    assert "| pong-hard | 1 | mask / rank1 | 90.0 / 92.5 | 90.0 / 92.5 | 90.0 / 92.5 |" in text
    assert "| shapes-hard | 0 |" not in text.split("## What the slots track")[1].split("##")[0]


def test_fig1_from_pickplace_records(tmp_path):
    recs = []
    for L in (1, 2):
        for s in range(3):
            r = fake_record(f"pickplace-soft-l{L}", s, 0.0)
            r["eval"] = {"zero_shot": {"position": {"rmse": 1.0 + L + s}, "ranking": {"3cm": {"hits@1": 0.5}}}}
            recs.append(r)
    pts = tables.fig1_points(tables.group(recs))
    assert pts["soft"][2]["rmse"] == [3.0, 4.0, 5.0] and pts["soft"][1]["hits"] == [50.0] * 3
    md = tables.fig1_markdown(pts)
    assert "| soft | 2 | 3 | 4.00 ± 2.48 | 50.0 ± 0.00 | 1.36 / 96.3 |" in md
    text = report.build_report(recs, tmp_path / "figs", "figs")
    assert (tmp_path / "figs/fig1.png").exists() and "## Fig. 1" in text
    assert "fit-" not in text                             # no record logged the per-epoch fit
    for e in recs[0]["epochs"]:
        e["fit_train"], e["fit_eval"] = 0.01, {"model": 0.05, "no_change": 0.1, "ratio": 0.5}
    text = report.build_report(recs, tmp_path / "figs", "figs")
    assert "![pickplace-soft-l1 one-step fit](figs/fit-pickplace-soft-l1.png)" in text
    assert "fit-pickplace-soft-l2" not in text
    assert (tmp_path / "figs/fit-pickplace-soft-l1.png").stat().st_size > 1000


def test_report_errors(tmp_path):
    with pytest.raises(ActionbindError, match="no such results"):
        results.load_records([tmp_path / "nowhere"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ActionbindError, match="no result records"):
        report.write_report([str(tmp_path / "empty")], str(tmp_path / "r.md"))
    bad = tmp_path / "bad" / "seed0.json"
    bad.parent.mkdir()
    bad.write_text('{"format": "other"}')
    with pytest.raises(ActionbindError, match="not an actionbind results record"):
        results.load_records([bad])
    results.write_record(tmp_path / "a", fake_record("shapes-hard", 0, 99.0))
    results.write_record(tmp_path / "b", fake_record("shapes-hard", 0, 98.0))
    with pytest.raises(ActionbindError, match="two records of shapes-hard seed 0"):
        results.load_records([tmp_path / "a", tmp_path / "b"])


def test_paper_row_keeps_the_means():
    row = presets.paper_row("shapes-hard-quick")
    assert row["horizons"]["10"] == {"hits@1": pytest.approx(0.934), "mrr": pytest.approx(0.943)}
    assert row["slot_correlation"] == 0.08


def test_unseen_queries_table(tmp_path):
    plain = fake_record("shapes-hard", 0, 98.0)
    pong = fake_record("pong-hard", 1, 60.0)
    pong["eval"]["episodes"] = 1000
    for h, n in (("1", 855), ("5", 1000)):
        pong["eval"]["horizons"][h]["unseen"] = {"queries": n, "hits@1": 0.5, "mrr": 0.625}
    pong["eval"]["horizons"]["10"]["unseen"] = {"queries": 0}               # nothing left to average
    assert tables.unseen_markdown(tables.group([plain])) == ""
    md = tables.unseen_markdown(tables.group([plain, pong])).splitlines()
    assert len(md) == 3 and md[2] == ("| pong-hard | 1 | 60.0 / 50.0 | 61.0 / 62.5 | 855 of 1000 | 60.0 / 50.0 | "
                                      "61.0 / 62.5 | 1000 of 1000 | 60.0 / - | 61.0 / - | 0 of 1000 |")
    text = report.build_report([plain, pong], tmp_path / "figs", "figs")
    assert "## Queries not seen in training" in text and md[2] in text
    assert "## Queries not seen in training" not in report.build_report([plain], tmp_path / "f2", "f2")


@pytest.mark.parametrize("binding_seeds,title", [(1, "shapes-hard (1 seed)"), (2, "shapes-hard (2 seeds)")])
def test_attention_title_counts_the_seeds_summed(tmp_path, monkeypatch, binding_seeds, title):
    recs = [fake_record("shapes-hard", s, 99.0, binding=0.9 if s < binding_seeds else None) for s in range(3)]
    seen = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: seen.append(fig.axes[0].get_title()))
    figures.plot_attention("shapes-hard", recs, tmp_path / "a.png")
    assert seen == [title]
