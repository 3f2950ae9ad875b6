"""actionbind: object-factored world models that bind actions to objects.

A reimplementation of "Binding Actions to Objects in World Models" (Biza, Platt, van de Meent, Wong,
Kipf, ICLR 2022 OSC workshop): C-SWM with soft and hard action attention, its environments, datasets,
training and evaluation.

``actionbind.load_run(path)`` loads a trained run for use from Python (:mod:`actionbind.api`).
"""

__version__ = "0.1.0"
__all__ = ["load_run", "Run", "__version__"]


def __getattr__(name):   # the API needs torch: import it only when it is used
    if name in ("load_run", "Run"):
        from actionbind import api

        return getattr(api, name)
    raise AttributeError(f"module 'actionbind' has no attribute {name!r}")
