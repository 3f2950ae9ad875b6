"""actionbind: object-factored world models that bind actions to objects.

A reimplementation of "Binding Actions to Objects in World Models" (Biza, Platt, van de Meent, Wong,
Kipf, ICLR 2022 OSC workshop): C-SWM with soft and hard action attention, its environments, datasets,
training and evaluation.

``actionbind.load_run(path)`` loads a trained run for use from Python (:mod:`actionbind.api`), and
``actionbind.load_pretrained(row)`` a model of the zoo by the name of its results row (:mod:`actionbind.zoo`).
"""

import importlib

__version__ = "0.1.0"
__all__ = ["load_run", "load_pretrained", "Run", "__version__"]

_LAZY = {"load_run": "actionbind.api", "Run": "actionbind.api", "load_pretrained": "actionbind.zoo"}
"""Names whose modules need torch, imported on first use so that ``import actionbind`` stays light."""


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    try:                                  # a submodule by attribute: ``actionbind.api``, ``actionbind.zoo``
        return importlib.import_module(f"actionbind.{name}")
    except ModuleNotFoundError as e:
        if e.name != f"actionbind.{name}":
            raise
    raise AttributeError(f"module 'actionbind' has no attribute {name!r}")
