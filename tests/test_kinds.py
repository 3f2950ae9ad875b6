"""The model-kind specs and the binding registry (``actionbind.kinds``): entry points that load, a light import,
registrations that agree with their classes."""

import dataclasses
import subprocess
import sys

import pytest

from actionbind.errors import ActionbindError
from actionbind.kinds import BINDINGS, KINDS, ModelSpec, binding_names, get_binding, spec_for


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_entry_point_of_a_spec_loads(kind):
    spec = spec_for(kind)
    entries = [f.name for f in dataclasses.fields(ModelSpec) if f.name not in ("name", "doc", "legacy_key")
               and isinstance(getattr(spec, f.name), str)]
    assert len(entries) == 12
    for field in entries:
        assert spec.load(field) is not None, field
    assert spec.load("config")().kind == kind                                # the config's tag names its spec


def test_unknown_kind_names_the_known_ones():
    with pytest.raises(ActionbindError, match=r"unknown model kind 'x'; known: cswm, fwm"):
        spec_for("x")


def test_builtin_registrations_agree_with_their_classes():
    assert list(BINDINGS) == ["copy", "indexed", "soft", "hard"]
    for name, spec in BINDINGS.items():
        b = spec.load()
        assert (b.name, tuple(b.kinds)) == (name, spec.kinds) and spec.doc
    assert binding_names("fwm") == ("copy", "soft")
    with pytest.raises(ActionbindError, match="must be one of copy, soft for a fwm model, got 'hard'"):
        get_binding("hard", "fwm")


def test_configs_validate_without_torch():
    code = ("import sys, actionbind.config as c, actionbind.presets; c.ModelConfig(binding='soft'); "
            "assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
