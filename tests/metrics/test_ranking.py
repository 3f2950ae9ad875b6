import numpy as np
import pytest

from actionbind.metrics import duplicate_pairs, hits_at, mrr, positive_ranks, ranking_metrics, slot_correlation
from actionbind.metrics.correlation import pairwise_slot_correlations


def reference_ranks(tgt, pred, ids=None, dedup="none"):
    """The original evaluation, literally: prepend the diagonal as column 0, stable-sort each row."""
    tgt = np.asarray(tgt, np.float32).reshape(len(tgt), -1)
    pred = np.asarray(pred, np.float32).reshape(len(pred), -1)
    n = len(tgt)
    ranks = []
    for i in range(n):
        row = np.array([np.sum((tgt[i] - pred[j]) ** 2, dtype=np.float32) for j in range(n)], np.float32)
        cols = list(range(n))
        if dedup == "mask":
            cols = [j for j in cols if j == i or not np.array_equal(ids[j], ids[i])]
        full = np.concatenate([[row[i]], row[cols]])
        order = np.argsort(full, kind="stable")
        rank = int(np.flatnonzero(order == 0)[0])
        if dedup == "rank1" and rank > 0:
            top = cols[order[0] - 1]
            if np.array_equal(ids[top], ids[i]):
                rank = 0
        ranks.append(rank)
    return np.array(ranks)


def tied_case(rng, n=60, c=6):
    """Embeddings on a coarse grid with many exact duplicates, so ties and duplicate ids are common."""
    tgt = rng.integers(0, 3, (n, c)).astype(np.float32) * 0.5
    pred = tgt + rng.integers(-1, 2, (n, c)).astype(np.float32) * 0.5
    pred[::7] = pred[1::7][: len(pred[::7])] if n > 7 else pred[::7]  # exact duplicate predictions
    ids = rng.integers(0, 6, (n, 2))
    return tgt, pred, ids


@pytest.mark.parametrize("seed", range(5))
def test_ranks_match_stable_sort_reference_with_ties(seed):
    rng = np.random.default_rng(seed)
    tgt, pred, _ = tied_case(rng)
    got = positive_ranks(tgt, pred, chunk=7)
    np.testing.assert_array_equal(got, reference_ranks(tgt, pred))


@pytest.mark.parametrize("dedup", ["mask", "rank1"])
@pytest.mark.parametrize("seed", range(4))
def test_dedup_matches_reference(dedup, seed):
    rng = np.random.default_rng(seed)
    tgt, pred, ids = tied_case(rng)
    got = positive_ranks(tgt, pred, ids=ids, dedup=dedup, chunk=13)
    np.testing.assert_array_equal(got, reference_ranks(tgt, pred, ids, dedup))


def test_constructed_dedup_case():
    # Target 0's prediction is beaten by prediction 1, whose target is the same state.
    tgt = np.array([[0.0, 0.0], [5.0, 5.0], [9.0, 9.0]])
    pred = np.array([[1.0, 0.0], [0.1, 0.0], [9.0, 9.0]])
    ids = np.array([[7], [7], [3]])
    assert positive_ranks(tgt, pred).tolist()[0] == 1
    assert positive_ranks(tgt, pred, ids=ids, dedup="mask").tolist()[0] == 0
    assert positive_ranks(tgt, pred, ids=ids, dedup="rank1").tolist()[0] == 0
    ids2 = np.array([[7], [8], [3]])
    assert positive_ranks(tgt, pred, ids=ids2, dedup="mask").tolist()[0] == 1


def test_collapsed_embedding_is_optimistic_and_pessimistic_option():
    z = np.zeros((10, 4), np.float32)
    assert hits_at(positive_ranks(z, z), 1) == 1.0
    assert positive_ranks(z, z, ties="pessimistic").tolist() == [9] * 10


def test_random_negatives_subset():
    rng = np.random.default_rng(0)
    tgt = rng.normal(size=(200, 4))
    pred = tgt + rng.normal(scale=2.0, size=(200, 4))
    full = positive_ranks(tgt, pred)
    sub = positive_ranks(tgt, pred, negatives=20, seed=3)
    assert (sub <= 20).all() and (sub <= full).all()
    # Brute force: the subset rank counts closer candidates among the same sampled negatives.
    g = np.random.default_rng(3)
    for i in range(200):
        draws = g.choice(199, 20, replace=False)
        cand = draws + (draws >= i)
        d = ((tgt[i] - pred[cand]) ** 2).sum(1).astype(np.float32)
        dpos = np.float32(((tgt[i] - pred[i]) ** 2).sum())
        if abs(d - dpos).min() > 1e-4:  # skip float-order edge cases
            assert sub[i] == (d < dpos).sum()
    with pytest.raises(ValueError):
        positive_ranks(tgt, pred, negatives=200)


def test_hits_and_mrr():
    ranks = np.array([0, 1, 4, 9, 20])
    assert hits_at(ranks, 1) == 0.2 and hits_at(ranks, 5) == 0.6 and hits_at(ranks, 10) == 0.8
    assert mrr(ranks) == pytest.approx(np.mean([1, 1 / 2, 1 / 5, 1 / 10, 1 / 21]))
    assert set(ranking_metrics(ranks)) == {"hits@1", "hits@5", "hits@10", "mrr"}


def test_chunking_does_not_change_ranks():
    rng = np.random.default_rng(1)
    tgt, pred = rng.normal(size=(300, 10)), rng.normal(size=(300, 10))
    np.testing.assert_array_equal(positive_ranks(tgt, pred, chunk=1000), positive_ranks(tgt, pred, chunk=17))


def test_duplicate_pairs():
    ids = np.array([[1, 2], [1, 2], [3, 4], [1, 2], [3, 4], [0, 0]])
    assert duplicate_pairs(ids) == 3 + 1


def test_slot_correlation_against_corrcoef():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(500, 4, 3))
    z[:, 1] = 0.5 * z[:, 0] + rng.normal(scale=0.1, size=(500, 3))
    r = pairwise_slot_correlations(z)
    pairs = [(i, j) for i in range(4) for j in range(i + 1, 4)]
    brute = np.array([[np.corrcoef(z[:, i, d], z[:, j, d])[0, 1] for (i, j) in pairs] for d in range(3)])
    np.testing.assert_allclose(r, brute, atol=1e-12)
    assert slot_correlation(z) == pytest.approx(np.abs(brute).mean())
    copies = np.repeat(z[:, :1], 4, axis=1)
    assert slot_correlation(copies) == pytest.approx(1.0)


def test_slot_correlation_constant_dim_is_nan():
    z = np.random.default_rng(0).normal(size=(50, 3, 2))
    z[:, 2, 1] = 1.0
    assert np.isnan(slot_correlation(z))


def test_distance_parts_decompose_the_distance(rng):
    from actionbind.metrics.ranking import candidate_distances, distance_parts

    start, target = rng.normal(size=(5, 3, 4)), rng.normal(size=(5, 3, 4))
    cands = rng.normal(size=(5, 7, 3, 4))
    motion, toward = distance_parts(start, target, cands)
    base = ((target - start) ** 2).sum((1, 2))
    np.testing.assert_allclose(base[:, None] + motion - 2 * toward, candidate_distances(target, cands),
                               rtol=1e-5, atol=1e-5)
    for n in range(5):                                   # brute force, one candidate at a time
        for j in range(7):
            m = (cands[n, j] - start[n]).ravel()
            assert motion[n, j] == pytest.approx(m @ m)
            assert toward[n, j] == pytest.approx(m @ (target[n] - start[n]).ravel())


def test_motion_diagnostics_known_case():
    from actionbind.metrics.ranking import motion_diagnostics

    # row 0: the positive moves most but away from the target (it ranks last); row 1: a tie on motion.
    motion = np.array([[4.0, 1.0, 1.0], [2.0, 2.0, 1.0]])
    toward = np.array([[-1.0, 0.5, 0.0], [1.0, 0.0, 1.0]])
    d = motion_diagnostics(motion, toward)
    assert d["positive_motion"] == 3.0 and d["negative_motion"] == pytest.approx(1.25)
    assert d["positive_toward"] == 0.0 and d["negative_toward"] == pytest.approx(0.375)
    assert d["positive_moves_most"] == 1.0                 # the tie in row 1 counts for the positive
    assert d["positive_toward_most"] == 0.5                # row 1 ties at 1.0; row 0 is behind
    assert d["positive_worse_than_start"] == 0.5           # row 0: 4 > -2; row 1: 2 > 2 is false
    assert motion_diagnostics(np.zeros((0, 3)), np.zeros((0, 3))) == {"rows": 0}
    with pytest.raises(ValueError):
        motion_diagnostics(motion, toward[:, :2])
