"""The shipped models reproduce their records (slow: evaluates every model the repository's zoo ships).

For each record of ``results/`` that names a shipped file under ``weights``, ``actionbind eval`` of that file
(``--pretrained ROW`` for a row's lowest seed) on the record's eval data must give the evaluation the record
holds for the shipped weights. Missing eval sets are collected first with their collect preset.
"""

import json
from pathlib import Path

import pytest

from actionbind import presets, results, runs, zoo
from actionbind.cli import main

ROOT = Path(__file__).parents[1]


def shipped():
    if not (ROOT / "results").is_dir():
        return []
    recs = [r for r in results.load_records([ROOT / "results"]) if r.get("weights")]
    return [pytest.param(r, id=f"{r['row']}-seed{r['seed']}") for r in recs
            if (ROOT / "zoo" / r["row"] / f"seed{r['seed']}.safetensors").exists()]


def _metrics(evaluation):
    return {k: v for k, v in runs.flat_metrics(evaluation).items() if "seconds" not in k}


@pytest.mark.slow
@pytest.mark.parametrize("record", shipped() or [pytest.param(None, marks=pytest.mark.skip("the zoo ships nothing"))])
def test_a_shipped_model_reproduces_its_record(record, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)                            # records name their data relative to the repository
    monkeypatch.setenv("ACTIONBIND_ZOO", str(ROOT / "zoo"))
    data = record["weights"]["eval"]["data"]
    if not Path(data).exists():
        name = presets.collect_preset_for(data)
        assert name, f"no collect preset writes {data}"
        assert main(["collect", name]) == 0
    file = ROOT / "zoo" / record["row"] / f"seed{record['seed']}.safetensors"
    assert runs.file_sha256(file) == record["weights"]["sha256"]
    lowest = zoo.rows(ROOT / "zoo")[record["row"]][0] == record["seed"]
    target = ["--pretrained", record["row"]] if lowest else [str(file)]
    out = tmp_path / "eval.json"
    assert main(["eval", *target, "--json", str(out)]) == 0
    got, want = _metrics(json.loads(out.read_text())), _metrics(record["weights"]["eval"])
    assert got.keys() >= want.keys()
    for k, v in want.items():
        assert got[k] == pytest.approx(v, abs=1e-4), k
