"""Model kinds and action bindings: one frozen :class:`ModelSpec` per kind, one registry of bindings.

A model config's ``kind`` names its spec (:func:`spec_for`). Whatever the rest of the code asks about a kind is a
field of the spec: its config class, how the model is built, which data it trains on and how a data file is
checked, how a run is evaluated and its results printed, how the Python API feeds it observations and how the
benchmark times it. Code-valued fields are ``"module:attr"`` entry points, as in Gymnasium's registry, imported by
:meth:`ModelSpec.load` when used, so this module imports neither torch nor the simulators: the configs validate
against it.

Bindings (the classes of :mod:`actionbind.models.bindings`) are registered by name in :data:`BINDINGS`, each with
the model kinds it works with. A new binding is one class and one line, ``register_binding(MyBinding())``; config
validation (``model.binding``) and the models read the registry.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from actionbind.errors import ActionbindError


def load_entry(entry: str) -> Any:
    """The object an entry point ``"package.module:attr"`` names (``attr`` may be dotted), imported now."""
    module, _, attr = entry.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part)
    return obj


@dataclass(frozen=True)
class ModelSpec:
    """What the code needs to know about one model kind; entry-point fields are imported only when used."""

    name: str
    """The kind tag of the model config (``model.kind`` in ``config.json``)."""
    doc: str
    """One line: what the kind models."""
    config: str
    """Entry point of the model config class (a frozen dataclass with ``kind`` and ``binding`` fields)."""
    legacy_key: str
    """Key of the kind's model settings in the ``config.json`` layout from before the kind became a tag of
    ``model`` (``model_kind`` beside the sections ``model`` and ``fwm``)."""
    model: str
    """Entry point of the model class: ``cls(model_cfg)`` is a fresh model."""
    compiled_kernels: bool
    """Whether the model has compiled CPU kernels (``--kernels compiled``; without them training runs eager)."""
    kernels_engage: str
    """Entry point of ``fn(model_cfg, batch) -> bool``: whether a training batch reaches a compiled kernel's size
    threshold (``--kernels auto`` compiles only then)."""
    training_set: str
    """Entry point of the training-data class: ``cls.for_training(train_cfg, device)`` has ``len`` and
    ``batch(idx) -> (obs, action, next_obs)``."""
    open_data: str
    """Entry point opening a data file of the kind read-only after checking its format: ``f(path) -> h5py.File``."""
    check_data: str
    """Entry point of the kind's checks of a data file against a training config (from the file's attributes
    and dataset shapes, or its data read through ``info["path"]``): ``f(cfg, what, info, role, horizon)`` raises a
    one-line error."""
    evaluate_run: str
    """Entry point of the end-of-training evaluation on the config's eval data: ``f(run_dir, train_cfg, save)``."""
    eval_config: str
    """Entry point of the options class of ``actionbind eval`` for a run of the kind."""
    evaluate: str
    """Entry point of ``actionbind eval``: ``f(eval_cfg, train_cfg) -> results``."""
    format_result: str
    """Entry point of the printed summary of an evaluation: ``f(name, result, preset) -> str``."""
    api_input: str
    """Entry point turning env observations into model input for :class:`actionbind.api.Run`:
    ``f(obs, model_cfg, device) -> (x [B, ...], single)``."""
    bench_encoders: tuple[str, ...]
    """The names of ``actionbind bench --encoders`` whose models are of this kind."""
    bench: str
    """Entry point of the :class:`actionbind.bench_kinds.KindBench` that builds and feeds those models."""

    def load(self, field: str) -> Any:
        """The object the entry-point field ``field`` names, e.g. ``spec.load("model")``."""
        return load_entry(getattr(self, field))


KINDS: dict[str, ModelSpec] = {s.name: s for s in (
    ModelSpec(
        name="cswm", doc="image world model of the grid worlds and Atari (C-SWM with an action binding)",
        config="actionbind.config.models:ModelConfig", legacy_key="model",
        model="actionbind.models.world_model:WorldModel", compiled_kernels=True,
        kernels_engage="actionbind.kernels:engages_cswm",
        training_set="actionbind.data.datasets:TransitionSet", open_data="actionbind.data.hdf5:open_dataset",
        check_data="actionbind.data.checks:check_episodes",
        evaluate_run="actionbind.evaluate.gridworld:evaluate_training_run",
        eval_config="actionbind.config.evaluation:EvalConfig",
        evaluate="actionbind.evaluate.gridworld:evaluate_options",
        format_result="actionbind.report.tables:format_eval", api_input="actionbind.api:image_input",
        bench_encoders=("small", "medium", "large"), bench="actionbind.bench_kinds:CSWM_BENCH"),
    ModelSpec(
        name="fwm", doc="factored world model of the pick-and-place benchmark (one crop per object)",
        config="actionbind.config.models:FWMConfig", legacy_key="fwm",
        model="actionbind.models.fwm:FactoredWorldModel", compiled_kernels=True,
        kernels_engage="actionbind.kernels:engages_fwm",
        training_set="actionbind.data.pickplace.datasets:PickPlaceTransitions",
        open_data="actionbind.data.pickplace.store:open_pickplace", check_data="actionbind.data.checks:check_pickplace",
        evaluate_run="actionbind.evaluate.pickplace:evaluate_training_run",
        eval_config="actionbind.config.evaluation:FWMEvalConfig",
        evaluate="actionbind.evaluate.pickplace:evaluate_options",
        format_result="actionbind.report.tables:format_fwm", api_input="actionbind.api:factored_input",
        bench_encoders=("fwm",), bench="actionbind.bench_kinds:FWM_BENCH"),
)}
"""The model kinds by name."""

DEFAULT_KIND = "cswm"
"""The kind of ``TrainConfig``'s default model (``actionbind eval --help`` without a run lists its options)."""


def spec_for(kind: str | None) -> ModelSpec:
    """The spec of a model kind; a one-line :class:`ActionbindError` naming the known kinds otherwise."""
    spec = KINDS.get(kind) if isinstance(kind, str) else None
    if spec is None:
        raise ActionbindError(f"unknown model kind {kind!r}; known: {', '.join(KINDS)}")
    return spec


def config_classes() -> tuple[type, ...]:
    """The model config classes of every kind."""
    return tuple(spec.load("config") for spec in KINDS.values())


# -- bindings --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BindingSpec:
    """A registered binding: its name, the model kinds it works with, and the binding itself."""

    name: str
    """The value of ``model.binding`` that selects it."""
    kinds: tuple[str, ...]
    """The model kinds it works with; configs of other kinds refuse its name."""
    entry_point: Any
    """The binding: an object of a :class:`actionbind.models.bindings.Binding` subclass, or the ``"module:attr"``
    of such a class (imported and instantiated when a model is built)."""
    doc: str = ""
    """One line: how the action reaches the slots."""

    def load(self) -> Any:
        """The binding object (bindings hold no parameters: one object serves every model)."""
        b = load_entry(self.entry_point) if isinstance(self.entry_point, str) else self.entry_point
        return b() if isinstance(b, type) else b


BINDINGS: dict[str, BindingSpec] = {}
"""The registered bindings by name, in registration order (the order error messages list them in)."""


def register_binding(binding: Any) -> BindingSpec:
    """Register a binding: a :class:`BindingSpec`, or an object of a
    :class:`~actionbind.models.bindings.Binding` subclass, whose ``name`` and ``kinds`` it is registered under
    (``register_binding(Half())``). A name already registered, or a kind that does not exist, is refused."""
    if not isinstance(binding, BindingSpec):
        doc = (type(binding).__doc__ or "").strip().split("\n")[0]
        binding = BindingSpec(binding.name, tuple(binding.kinds), binding, doc)
    if not binding.name or binding.name in BINDINGS:
        raise ActionbindError(f"binding name {binding.name!r} is empty or taken; registered: {', '.join(BINDINGS)}")
    unknown = [k for k in binding.kinds if k not in KINDS]
    if unknown or not binding.kinds:
        raise ActionbindError(f"binding {binding.name!r}: unknown model kinds {unknown}; known: {', '.join(KINDS)}")
    BINDINGS[binding.name] = binding
    return binding


def unregister_binding(name: str) -> None:
    """Remove a registered binding (tests that register their own)."""
    if name not in BINDINGS:
        raise ActionbindError(f"no binding {name!r} is registered; registered: {', '.join(BINDINGS)}")
    del BINDINGS[name]


def binding_names(kind: str) -> tuple[str, ...]:
    """The names of the bindings that work with model kind ``kind``."""
    return tuple(name for name, b in BINDINGS.items() if kind in b.kinds)


def get_binding(name: str, kind: str) -> Any:
    """The binding object of ``name`` for a model of kind ``kind``."""
    spec = BINDINGS.get(name)
    if spec is None or kind not in spec.kinds:
        raise ActionbindError(f"model.binding must be one of {', '.join(binding_names(kind))} for a {kind} model, "
                              f"got {name!r}")
    return spec.load()


for _builtin in (
        BindingSpec("copy", ("cswm", "fwm"), "actionbind.models.bindings:Copy",
                    "every slot receives the same action vector (C-SWM's and FWM's baseline)"),
        BindingSpec("indexed", ("cswm",), "actionbind.models.bindings:Indexed",
                    "slot a // 4 receives one_hot(a % 4) (the original C-SWM setting)"),
        BindingSpec("soft", ("cswm", "fwm"), "actionbind.models.bindings:Soft",
                    "slot k receives alpha_k * value(a) (soft action attention)"),
        BindingSpec("hard", ("cswm",), "actionbind.models.bindings:Hard",
                    "the action goes to one slot, argmax alpha (hard action attention)")):
    register_binding(_builtin)
