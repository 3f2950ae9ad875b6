"""Configuration as frozen dataclasses: the model, training, collection and evaluation settings.

Every field carries a one-line docstring (shown by ``actionbind <verb> --help``) and is checked once, when the
config is built. Named paper settings are in :mod:`actionbind.presets`. The resolved config is saved as
``config.json`` in every run folder.

* :mod:`~actionbind.config.models`: :class:`ModelConfig` (grid worlds, Atari) and :class:`FWMConfig` (pick and place);
* :mod:`~actionbind.config.training`: :class:`TrainConfig`, and :func:`train_config_from_dict` for ``config.json``;
* :mod:`~actionbind.config.collection`: the ``collect`` settings of each environment family;
* :mod:`~actionbind.config.evaluation`: :class:`EvalConfig` and :class:`FWMEvalConfig`.
"""

from actionbind.config.collection import AtariCollectConfig, CollectConfig, PickPlaceCollectConfig
from actionbind.config.evaluation import EvalConfig, FWMEvalConfig
from actionbind.config.models import EncoderKind, FWMConfig, ModelConfig
from actionbind.config.training import NAME_MAX, Precision, TrainConfig, to_dict, train_config_from_dict

__all__ = ["AtariCollectConfig", "CollectConfig", "EncoderKind", "EvalConfig", "FWMConfig", "FWMEvalConfig",
           "ModelConfig", "NAME_MAX", "PickPlaceCollectConfig", "Precision", "TrainConfig", "to_dict",
           "train_config_from_dict"]
