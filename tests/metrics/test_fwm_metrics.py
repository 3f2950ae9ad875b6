"""Pick-and-place metrics: position RMSE, candidate ranking, perturbations, probe."""

import numpy as np
import pytest
import torch

from actionbind.envs.pickplace import config as C
from actionbind.data.pickplace.negatives import perturb_actions, sample_negatives
from actionbind.metrics.probe import train_probe
from actionbind.metrics import candidate_ranks, hits_at, mrr, position_rmse


def test_position_rmse_reference():
    true = np.zeros((2, 6, 3))
    pred = np.zeros((2, 6, 3))
    pred[..., 0] = 3.0                                    # error (3, 0, 0) on every object
    assert position_rmse(pred, true) == pytest.approx(np.sqrt(9 / 3))
    assert position_rmse(pred, true, kind="euclidean") == pytest.approx(3.0)
    iso = np.ones((4, 6, 3))                              # isotropic error: Euclidean is sqrt(3) larger
    assert position_rmse(iso, 0 * iso, kind="euclidean") == pytest.approx(np.sqrt(3) * position_rmse(iso, 0 * iso))
    mask = np.zeros((2, 6), bool)
    mask[:, 0] = True
    pred[:, 1:] = 100.0                                   # masked-out objects do not count
    assert position_rmse(pred, true, mask=mask) == pytest.approx(np.sqrt(3))
    with pytest.raises(ValueError):
        position_rmse(pred[..., :2], true[..., :2])


def test_candidate_ranks_reference():
    target = np.zeros((3, 2))
    cands = np.array([[[1, 0], [2, 0], [0.5, 0]],         # one negative closer: rank 1
                      [[1, 0], [1, 0], [3, 0]],           # a tie: optimistic 0, pessimistic 1
                      [[0, 0], [1, 0], [2, 0]]], float)   # best: rank 0
    assert candidate_ranks(target, cands).tolist() == [1, 0, 0]
    assert candidate_ranks(target, cands, ties="pessimistic").tolist() == [1, 1, 0]
    r = candidate_ranks(target, cands)
    assert hits_at(r, 1) == pytest.approx(2 / 3) and mrr(r) == pytest.approx((0.5 + 1 + 1) / 3)


def test_rank_diagnostics_reference():
    """Against counts by hand, ties included: where the positive (column 0) stands among its candidates."""
    from actionbind.metrics.ranking import candidate_distances, rank_diagnostics

    target = np.zeros((4, 1))
    cands = np.array([[[2], [1], [0.5]],          # farthest of all: rank 2, last
                      [[1], [1], [3]],            # a tie with the positive: rank 0, a tied row
                      [[0], [1], [2]],            # best: rank 0
                      [[1.5], [1], [2]]], float)  # one closer: rank 1
    d = candidate_distances(target, cands)
    np.testing.assert_allclose(d, cands[..., 0] ** 2)
    out = rank_diagnostics(d)
    assert out["rank_counts"] == [2, 1, 1] and out["candidates"] == 3 and out["rows"] == 4
    assert out["last"] == pytest.approx(1 / 4) and out["tied_rows"] == pytest.approx(1 / 4)
    assert out["negatives_closer"] == pytest.approx((2 / 2 + 0 + 0 + 1 / 2) / 4)
    assert out["chance_hits@1"] == pytest.approx(1 / 3)
    assert out["positive_distance_mean"] == pytest.approx((4 + 1 + 0 + 2.25) / 4)
    assert out["negative_distance_mean"] == pytest.approx((1 + 0.25 + 1 + 9 + 1 + 4 + 1 + 4) / 8)
    # a positive drawn like its negatives stands in the middle on average
    rng = np.random.default_rng(0)
    assert rank_diagnostics(rng.random((4000, 11)))["negatives_closer"] == pytest.approx(0.5, abs=0.02)
    assert rank_diagnostics(np.zeros((0, 11))) == {"rows": 0}


def test_perturbation_within_eps_and_workspace():
    rng = np.random.default_rng(0)
    acts = np.array([[0.5, 0.0], [0.36, -0.149], [0.64, 0.1]])
    for _ in range(200):
        p = perturb_actions(acts, 0.03, rng)
        assert p.shape == acts.shape
        assert (np.linalg.norm(p - acts, axis=1) <= 0.03 + 1e-12).all()
        assert (p[:, 0] >= C.WORKSPACE[0][0]).all() and (p[:, 1] <= C.WORKSPACE[1][1]).all()
    assert not np.allclose(perturb_actions(acts, 0.03, rng), acts)


def test_negatives_resampled_while_reaching_goal():
    rng = np.random.default_rng(1)
    acts = np.full((4, 2), [0.5, 0.0])
    calls = {"n": 0}

    def goal_first_three(seq):                            # a fake simulator: the first 3 replays reach the goal
        assert (np.linalg.norm(seq - acts, axis=1) <= 0.03 + 1e-12).all()
        calls["n"] += 1
        return calls["n"] <= 3
    negs, resampled = sample_negatives(acts, 0.03, 10, rng, goal_first_three)
    assert negs.shape == (10, 4, 2) and resampled == 3 and calls["n"] == 13
    negs, resampled = sample_negatives(acts, 0.03, 10, rng, lambda s: True, max_tries=5)
    assert negs is None and resampled == 5                # the cap drops the demo
    negs, resampled = sample_negatives(acts, 0.03, 2, rng, None)
    assert negs.shape == (2, 4, 2) and resampled == 0


def test_probe_training_lowers_error():
    g = torch.Generator().manual_seed(0)
    z = torch.randn(400, 6, 8, generator=g)
    w = torch.randn(8, 3, generator=g) * 5
    target = z @ w + torch.tensor([50.0, 0.0, 1.5])       # positions in cm, linear in the latent
    probe, losses = train_probe(z, target, epochs=5, batch=64)
    with torch.no_grad():
        pred = probe(z).numpy()
    rmse = position_rmse(pred, target.numpy())
    mean_rmse = position_rmse(np.broadcast_to(target.numpy().reshape(-1, 3).mean(0), pred.shape), target.numpy())
    assert losses[-1] < losses[0] and rmse < 0.5 * mean_rmse


def test_a_centred_positive_ranks_binomially():
    """Why a model that ignores which action is right scores Hits@1 far below 1 / M on perturbed copies: with a
    rollout linear in the actions, a target it misses and copies a + delta around the true a (moves small against
    the miss, so the distance changes linearly in delta), each copy is closer with probability 1/2 and the
    positive's rank follows Binomial(M - 1, 1/2). (Larger moves add |J delta|^2 > 0 and favour the positive.)"""
    from math import comb

    from actionbind.metrics.ranking import rank_diagnostics

    rng = np.random.default_rng(0)
    N, M, A, C = 20000, 11, 8, 16
    W = rng.normal(size=(A, C))
    a = rng.normal(size=(N, 1, A))
    cands = np.concatenate([a, a + 1e-3 * rng.normal(size=(N, M - 1, A))], 1)       # [N, M, A] small moves
    target = a[:, 0] @ W + rng.normal(size=(N, C))                                     # missed by the model
    d = ((cands @ W - target[:, None]) ** 2).sum(-1)                                   # [N, M]
    out = rank_diagnostics(d)
    binom = np.array([comb(M - 1, k) for k in range(M)]) / 2 ** (M - 1)
    np.testing.assert_allclose(np.array(out["rank_counts"]) / N, binom, atol=0.01)
    assert out["negatives_closer"] == pytest.approx(0.5, abs=0.01) and out["rank_counts"][0] / N < 0.01
