"""The one dispatch point between the models' plain computation and the fast forms of ``actionbind.kernels``."""

import re
from pathlib import Path

import torch

from actionbind import kernels
from actionbind.config import ModelConfig
from actionbind.models.bindings import Binding, Hard, Soft
from actionbind.models.world_model import WorldModel

SRC = Path(__file__).resolve().parents[3] / "src" / "actionbind"


def test_reference_runs_the_plain_method_and_other_modes_the_fast_form():
    m = WorldModel(ModelConfig(binding="soft", hidden=16))
    kernels.set_kernels(m, "reference")
    assert kernels.implementation(m, "cswm.step", m.plain_step) == m.plain_step
    for mode in ("eager", "compiled"):
        kernels.set_kernels(m, mode)
        impl = kernels.implementation(m, "cswm.step", m.plain_step)
        assert impl.func is kernels.fast_form("cswm.step", m) and impl.args == (m,)


def test_binding_forms_are_per_class_with_a_generic_node_input():
    class Third(Binding):
        name = "third"

        def route(self, model, z, action):
            return action[:, None].expand(*z.shape[:2], action.shape[-1]) / 3

    class MySoft(Soft):             # a subclass may change the maths: it does not inherit Soft's fast forms
        pass

    generic = kernels.fast_form("binding.node_input", Third())
    assert generic is kernels.fast_form("binding.node_input", MySoft())
    assert kernels.fast_form("binding.node_input", Soft()) is not generic
    assert kernels.fast_form("binding.positive_energy", Hard()) is not None
    assert kernels.fast_form("binding.positive_energy", Third()) is None    # its plain energy runs in every mode
    assert kernels.fast_form("binding.factored_route", Soft()) is not None


def test_generic_fast_step_equals_the_plain_step_for_a_route_only_binding():
    class Third(Binding):
        name = "third"

        def route(self, model, z, action):
            return action[:, None].expand(*z.shape[:2], action.shape[-1]) / 3

    torch.manual_seed(0)
    m = WorldModel(ModelConfig(binding="copy", hidden=16)).double()
    m.binding = Third()
    z, a = torch.randn(4, 5, 2, dtype=torch.float64), torch.randn(4, 14, dtype=torch.float64)
    kernels.set_kernels(m, "eager")
    fast = m.step(z, a)
    kernels.set_kernels(m, "reference")
    torch.testing.assert_close(fast, m.step(z, a), rtol=1e-12, atol=1e-12)


def test_no_kernel_mode_tests_outside_the_kernels_package_and_the_dispatch_point():
    forks = re.compile(r"kernels\s*[!=]=")
    hits = [f"{p.relative_to(SRC)}:{i}" for p in SRC.rglob("*.py")
            if "kernels" not in p.relative_to(SRC).parts and p != SRC / "models" / "dispatch.py"
            for i, line in enumerate(p.read_text().splitlines(), 1) if forks.search(line)]
    assert not hits, hits


def test_model_files_read_layers_by_name():
    positional = re.compile(r"\.(edge|node|key|query|value|cnn|mlp|head)\[|= self\.(edge|node|key|cnn|mlp)$")
    hits = [f"{p.name}:{i}" for p in (SRC / "models").glob("*.py")
            for i, line in enumerate(p.read_text().splitlines(), 1) if positional.search(line)]
    assert not hits, hits
