"""Binding accuracy and the slot-object fit against constructed cases with known answers and brute force."""

import itertools

import numpy as np
import pytest

from actionbind.metrics.binding import TRACKED_R2, assign_slots, binding_accuracy, slot_object_fit, tracked_accuracy


def test_fit_recovers_a_permuted_affine_encoding(rng):
    M, J = 400, 4
    pos = rng.integers(0, 5, size=(M, J, 2)).astype(float)
    perm = [2, 0, 3, 1]                                   # slot k encodes object perm[k]
    A = rng.normal(size=(J, 2, 2)) + 2 * np.eye(2)
    z = np.stack([pos[:, perm[k]] @ A[k] + 3.0 for k in range(J)], 1)   # [M, K, 2], affine in the position
    r2 = slot_object_fit(z, pos)
    for k in range(J):
        assert r2[k, perm[k]] == pytest.approx(1.0, abs=1e-9)
        assert all(r2[k, j] < 0.2 for j in range(J) if j != perm[k])
    slot_of_object = assign_slots(r2)
    assert [int(slot_of_object[perm[k]]) for k in range(J)] == list(range(J))


def test_fit_matches_a_brute_force_regression(rng):
    z = rng.normal(size=(50, 3, 2))
    pos = rng.normal(size=(50, 2, 2)) + z[:, :2] * 0.5
    r2 = slot_object_fit(z, pos)
    for k, j in itertools.product(range(3), range(2)):
        x = np.c_[z[:, k], np.ones(50)]
        y = pos[:, j]
        coef = np.linalg.solve(x.T @ x, x.T @ y)
        ss_res = ((y - x @ coef) ** 2).sum()
        ss_tot = ((y - y.mean(0)) ** 2).sum()
        assert r2[k, j] == pytest.approx(1 - ss_res / ss_tot, rel=1e-9)


def test_fit_of_a_static_object_is_nan():
    z = np.random.default_rng(1).normal(size=(20, 2, 2))
    pos = np.zeros((20, 1, 2))
    assert np.isnan(slot_object_fit(z, pos)).all()


def test_fit_leaves_out_frames_where_an_object_is_off_the_screen(rng):
    """Slot 0 is affine in object 0's position on the frames where it is known; the NaN frames (the Pong ball
    between points) carry garbage embeddings that a fit over them would have to explain."""
    M = 300
    pos = rng.normal(size=(M, 2, 2))
    z = np.stack([pos[:, 0] @ np.array([[2.0, 0.5], [0.0, 1.0]]) + 1.0, rng.normal(size=(M, 2))], 1)  # [M, 2, 2]
    off = rng.random(M) < 0.3
    z[off, 0] = 50 * rng.normal(size=(off.sum(), 2))
    pos[off, 0] = np.nan
    r2 = slot_object_fit(z, pos)
    assert r2[0, 0] == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(r2[:, 1], slot_object_fit(z, pos[:, 1:])[:, 0], rtol=1e-12)  # all frames
    pos[:, 1] = np.nan                                    # never on the screen: no fit
    assert np.isnan(slot_object_fit(z, pos)[:, 1]).all()


def test_assignment_is_the_brute_force_optimum(rng):
    for _ in range(20):
        K, J = 5, int(rng.integers(1, 6))
        r2 = rng.uniform(-0.5, 1, size=(K, J))
        got = assign_slots(r2)
        best = max(itertools.permutations(range(K), J), key=lambda s: r2[list(s), range(J)].sum())
        assert r2[got, range(J)].sum() == pytest.approx(r2[list(best), range(J)].sum())
        assert len(set(got.tolist())) == J


def _exhaustive_assignment(r2):
    """The search assign_slots replaced: every assignment in lexicographic order, the first best kept."""
    r2 = np.nan_to_num(np.asarray(r2, dtype=np.float64), nan=0.0)
    K, J = r2.shape
    best, best_sum = None, -np.inf
    for slots in itertools.permutations(range(K), J):
        s = r2[list(slots), np.arange(J)].sum()
        if s > best_sum + 1e-12:
            best, best_sum = slots, s
    return np.asarray(best, dtype=np.int64)


def test_assignment_equals_the_exhaustive_search_ties_included(rng):
    """Recorded results name the slots the exhaustive search chose, so ties must break the same way: values
    drawn from a few levels (exact ties), NaN columns (objects that never move), and continuous values."""
    for case in range(300):
        K = int(rng.integers(1, 7))
        J = int(rng.integers(0, K + 1))
        if case % 3 == 0:
            r2 = rng.uniform(-0.5, 1, size=(K, J))
        else:
            r2 = rng.choice([0.0, 0.25, 0.5, 1.0], size=(K, J))
        if case % 3 == 2 and J:
            r2[:, rng.integers(J)] = np.nan
        np.testing.assert_array_equal(assign_slots(r2), _exhaustive_assignment(r2), err_msg=str(r2))


def test_assignment_of_more_than_nine_slots(rng):
    K = J = 14
    perm = rng.permutation(K)                             # object j is tracked by slot perm[j]
    r2 = rng.uniform(0, 0.3, size=(K, J))
    r2[perm, np.arange(J)] = rng.uniform(0.9, 1, size=J)
    np.testing.assert_array_equal(assign_slots(r2), perm)
    r2 = r2[:, :12]                                       # 14 slots, 12 objects
    r2[:, 3] = np.nan                                     # a static object: the lowest slot the others leave
    got = assign_slots(r2)
    assert np.array_equal(np.delete(got, 3), np.delete(perm[:12], 3))
    assert got[3] == min(set(range(K)) - set(np.delete(perm[:12], 3).tolist()))
    wide = rng.uniform(-0.5, 1, size=(12, 5))             # more slots than objects
    got = assign_slots(wide)
    best = max(itertools.permutations(range(12), 5), key=lambda s: wide[list(s), range(5)].sum())
    assert wide[got, range(5)].sum() == pytest.approx(wide[list(best), range(5)].sum())


def test_assignment_rejects_more_objects_than_slots():
    with pytest.raises(ValueError, match="one-to-one"):
        assign_slots(np.ones((2, 3)))


def test_binding_accuracy_known_case_with_ties():
    slot_of_object = np.array([1, 0, 2])                  # object 0 lives in slot 1, ...
    alpha = np.array([[0.1, 0.8, 0.1],                    # acted object 0 -> argmax slot 1: right
                      [0.5, 0.5, 0.0],                    # acted object 1 -> tie, first index 0: right
                      [0.5, 0.5, 0.0],                    # acted object 0 -> tie, first index 0: wrong
                      [0.2, 0.2, 0.6]])                   # acted object 2 -> slot 2: right
    acted = np.array([0, 1, 0, 2])
    res = binding_accuracy(alpha, acted, slot_of_object)
    assert res["accuracy"] == pytest.approx(0.75)
    assert res["mean_weight"] == pytest.approx((0.8 + 0.5 + 0.5 + 0.6) / 4)
    assert res["confusion"] == [[1, 1, 0], [1, 0, 0], [0, 0, 1]]


def test_binding_accuracy_matches_a_loop(rng):
    alpha = rng.dirichlet(np.ones(5), size=300)
    acted = rng.integers(0, 5, 300)
    slot_of_object = rng.permutation(5)
    res = binding_accuracy(alpha, acted, slot_of_object)
    hits = [int(np.argmax(a) == slot_of_object[o]) for a, o in zip(alpha, acted)]
    assert res["accuracy"] == pytest.approx(np.mean(hits))
    assert res["mean_weight"] == pytest.approx(np.mean([a[slot_of_object[o]] for a, o in zip(alpha, acted)]))
    assert np.asarray(res["confusion"]).sum() == 300


@pytest.mark.parametrize("acted", [np.array([3]), np.array([-1])])
def test_binding_accuracy_rejects_unknown_objects(acted):
    with pytest.raises(ValueError, match="acted_object"):
        binding_accuracy(np.ones((1, 3)) / 3, acted, np.array([0, 1, 2]))


def test_tracked_accuracy_drops_moves_into_a_slot_that_tracks_nothing():
    # Three objects; object 1's slot (2) fits nothing, so its moves count as bound but not as tracked.
    slot_of_object = np.array([0, 2, 1])
    r2_assigned = np.array([0.99, 0.001, 0.97])
    confusion = np.array([[5, 0, 1],                     # object 0: 5 into its slot 0
                          [0, 1, 4],                     # object 1: 4 into slot 2 (untracked)
                          [2, 3, 0]])                    # object 2: 3 into its slot 1
    assert tracked_accuracy(confusion, slot_of_object, r2_assigned) == pytest.approx(8 / 16)
    assert tracked_accuracy(confusion, slot_of_object, r2_assigned, min_r2=0.0) == pytest.approx(12 / 16)
    assert tracked_accuracy(confusion, slot_of_object, [0.99, np.nan, 0.97], min_r2=-1.0) == pytest.approx(8 / 16)
    assert tracked_accuracy(confusion, slot_of_object, [TRACKED_R2] * 3) == pytest.approx(12 / 16)   # >= counts


def test_tracked_accuracy_matches_a_loop_over_transitions(rng):
    for _ in range(10):
        K, J, N = 5, int(rng.integers(1, 6)), 200
        alpha = rng.dirichlet(np.ones(K), size=N)
        acted = rng.integers(0, J, N)
        slot_of_object = rng.permutation(K)[:J]
        r2 = rng.uniform(0, 1, J)
        res = binding_accuracy(alpha, acted, slot_of_object)
        want = np.mean([int(np.argmax(a) == slot_of_object[o] and r2[o] >= 0.5) for a, o in zip(alpha, acted)])
        assert tracked_accuracy(res["confusion"], slot_of_object, r2, 0.5) == pytest.approx(want)
        assert tracked_accuracy(res["confusion"], slot_of_object, np.ones(J)) == pytest.approx(res["accuracy"])


def test_tracked_accuracy_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="r2_assigned"):
        tracked_accuracy(np.ones((3, 3), int), [0, 1, 2], [1.0, 1.0])
    with pytest.raises(ValueError, match="at least one"):
        tracked_accuracy(np.zeros((2, 2), int), [0, 1], [1.0, 1.0])
