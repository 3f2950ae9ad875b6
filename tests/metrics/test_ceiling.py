import itertools
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from actionbind.cli import main
from actionbind.metrics.ceiling import partial_state_ceiling
from actionbind.metrics.ranking import positive_ranks


def brute(ids, keep, ks, dedup):
    """Reference: for each target, every order of its tied rivals, each equally likely."""
    flat = ids.reshape(len(ids), -1)
    hits = {k: [] for k in ks}
    rr = []
    for i in range(len(flat)):
        rivals = [j for j in range(len(flat)) if j != i and np.array_equal(flat[j, keep], flat[i, keep])
                  and not (dedup == "mask" and np.array_equal(flat[j], flat[i]))]
        orders = list(itertools.permutations([i] + rivals))
        ranks = [order.index(i) for order in orders]                 # 0-based, everything else strictly farther
        for k in ks:
            hits[k].append(np.mean([r < k for r in ranks]))
        rr.append(np.mean([1 / (r + 1) for r in ranks]))
    return {**{f"hits@{k}": float(np.mean(v)) for k, v in hits.items()}, "mrr": float(np.mean(rr))}


@pytest.mark.parametrize("dedup", ["mask", "none"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force(seed, dedup):
    rng = np.random.default_rng(seed)
    ids = rng.integers(0, 2, size=(14, 2, 2))                 # few values: many ties
    ids[1], ids[13, 0, 0] = ids[0], 5                         # a full duplicate, a target with no rival
    keep = [0, 1, 3]
    got = partial_state_ceiling(ids, keep, ks=(1, 2, 3), dedup=dedup)
    ref = brute(ids, keep, (1, 2, 3), dedup)
    for key, value in ref.items():
        assert got[key] == pytest.approx(value), key
    assert 0 < got["hits@1"] < got["hits@2"] <= got["hits@3"] <= 1 and 0 < got["ambiguous"] < 1


def test_resolving_everything_or_nothing():
    ids = np.arange(30).reshape(10, 3) % 4                    # rows 0 and 4 and 8 equal, and so on
    assert partial_state_ceiling(ids, [0, 1, 2], dedup="mask")["hits@1"] == 1.0     # duplicates are masked
    none = partial_state_ceiling(ids, [0, 1, 2], dedup="none")
    assert none["hits@1"] == pytest.approx((3 * 1 / 3 + 3 * 1 / 3 + 2 * 1 / 2 + 2 * 1 / 2) / 10)
    one = np.zeros((5, 1))                                    # every target looks the same: chance level
    assert partial_state_ceiling(one, [0], dedup="none")["hits@1"] == pytest.approx(1 / 5)
    assert partial_state_ceiling(one, [0], dedup="none")["mrr"] == pytest.approx(sum(1 / r for r in range(1, 6)) / 5)


def test_agrees_with_ranking_a_noisy_embedding():
    """An embedding of the kept part plus tiny noise, ranked by the evaluation's own code, scores the ceiling."""
    rng = np.random.default_rng(3)
    ids = rng.integers(0, 3, size=(60, 3))
    keep = [0, 2]
    want = partial_state_ceiling(ids, keep, ks=(1, 5))
    runs = []
    for s in range(300):
        noise = np.random.default_rng(100 + s)
        emb = ids[:, keep].astype(np.float32)                                      # [N, 2]
        tgt, pred = emb + 1e-3 * noise.standard_normal(emb.shape), emb + 1e-3 * noise.standard_normal(emb.shape)
        ranks = positive_ranks(tgt, pred, ids=ids, dedup="mask")
        runs.append([np.mean(ranks < 1), np.mean(ranks < 5), np.mean(1 / (ranks + 1))])
    h1, h5, m = np.mean(runs, 0)
    assert h1 == pytest.approx(want["hits@1"], abs=0.01) and h5 == pytest.approx(want["hits@5"], abs=0.01)
    assert m == pytest.approx(want["mrr"], abs=0.01)


def test_bad_arguments():
    with pytest.raises(ValueError, match=r"keep must name indices in \[0, 4\)"):
        partial_state_ceiling(np.zeros((3, 2, 2)), [4])
    with pytest.raises(ValueError, match="dedup must be none or mask"):
        partial_state_ceiling(np.zeros((3, 2)), [0], dedup="rank1")


def test_cli(shapes_data, capsys, tmp_path):
    _, ev = shapes_data
    with h5py.File(ev) as f:
        ids = f["positions"][:]                                                    # [E, T+1, K, 2]
    assert main(["ceiling", str(ev), "--keep", "0", "1", "--horizons", "1", "5", "--json"]) == 0
    out = capsys.readouterr().out.splitlines()
    result = json.loads(out[0])
    assert result["horizons"]["5"] == partial_state_ceiling(ids[:, 5], [0, 1])
    assert out[1].startswith(f"{Path(ev).name}, positions entries [0, 1], dedup mask: 1 step H@1 ")
    width = int(np.prod(ids.shape[2:]))
    assert main(["ceiling", str(ev), "--keep", *map(str, range(width))]) == 0
    assert "1 step H@1 100.0% MRR 100.0% (0.0% tied)" in capsys.readouterr().out
    assert main(["ceiling", str(ev), "--keep", str(width)]) == 1
    assert f"indices must lie in [0, {width})" in capsys.readouterr().err
    assert main(["ceiling", str(ev), "--keep", "0", "--horizons", "11"]) == 1
    assert main(["ceiling", str(ev)]) == 2                                          # a usage error
    assert "usage: actionbind ceiling" in capsys.readouterr().err
    assert main(["ceiling", str(tmp_path / "missing.h5"), "--keep", "0"]) == 1
    assert "dataset not found" in capsys.readouterr().err
