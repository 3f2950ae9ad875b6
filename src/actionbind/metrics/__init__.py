"""Evaluation metrics as pure functions on arrays (no models, no data loading)."""

from actionbind.metrics.ceiling import partial_state_ceiling
from actionbind.metrics.correlation import pairwise_slot_correlations, slot_correlation
from actionbind.metrics.position import position_rmse
from actionbind.metrics.ranking import candidate_ranks, duplicate_pairs, hits_at, mrr, positive_ranks, ranking_metrics

__all__ = ["positive_ranks", "hits_at", "mrr", "ranking_metrics", "duplicate_pairs", "slot_correlation",
           "pairwise_slot_correlations", "candidate_ranks", "position_rmse", "partial_state_ceiling"]
