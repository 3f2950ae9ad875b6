"""The one point where a model's plain computation meets its fast implementations.

A model file holds the plain computation of every operation: the maths of the papers, in the structure of the
original code. Where a faster form exists, the call site asks once which one runs::

    def step(self, z, action):
        return dispatch.implementation(self, "cswm.step", self.plain_step)(z, action)

:func:`implementation` answers ``plain`` itself when the module's ``kernels`` mode (set by
:func:`actionbind.kernels.set_kernels`) is ``reference``, and otherwise the fast form registered for the
operation, called as ``fast(owner, *args)`` in place of ``owner.method(*args)``, where ``owner`` is the object
``plain`` is bound to: the module, or a binding (the bindings are plain objects; the model's mode decides for
them). Eager against compiled kernels and the size thresholds are decided inside the fast forms, from the same
mode. An operation without a fast form for the owner runs ``plain`` in every mode.

Fast forms are registered with :func:`register` under an operation name and, optionally, the owner's class.
A class-specific form serves that exact class only (a subclass may change the maths, e.g. override a binding's
``route``), and a form registered without a class serves every other owner: a new binding that only defines
``route`` takes the generic fast form built from its ``route``. The forms of :mod:`actionbind.kernels`
(``cswm``, ``bindings``, ``fwm``) are imported on the first question, when the models exist; the models import
this module, never the kernels.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable

_FAST: dict[str, dict[type | None, Callable]] = {}
_BUILTIN = ("actionbind.kernels.cswm", "actionbind.kernels.bindings", "actionbind.kernels.fwm")
_loaded = False


def register(op: str, cls: type | None = None) -> Callable[[Callable], Callable]:
    """Decorator: the function is the fast form of ``op`` for owners of exactly the class ``cls`` (None: for
    every owner without a form of its own). It is called as ``fast(owner, *args)``."""
    def add(fn: Callable) -> Callable:
        _FAST.setdefault(op, {})[cls] = fn
        return fn
    return add


def fast_form(op: str, owner: object) -> Callable | None:
    """The fast form registered for ``op`` and ``owner`` (its class's own, else the generic one), or None."""
    global _loaded
    if not _loaded:
        for name in _BUILTIN:
            importlib.import_module(name)
        _loaded = True
    forms = _FAST.get(op, {})
    return forms.get(type(owner), forms.get(None))


def implementation(module, op: str, plain: Callable) -> Callable:
    """What computes ``op`` for ``module``: ``plain`` under ``reference`` kernels (or where no fast form exists),
    otherwise the registered fast form bound to ``plain``'s owner (``plain.__self__``, else ``module``)."""
    if module.kernels == "reference":
        return plain
    owner = getattr(plain, "__self__", module)
    fast = fast_form(op, owner)
    return plain if fast is None else functools.partial(fast, owner)
