"""Device and precision resolution, autocast and the allocator tuning."""

import sys

import pytest
import torch

from actionbind import precision
from actionbind.errors import ActionbindError


@pytest.mark.parametrize("fast,expected", [(True, "bf16"), (False, "fp32")])
def test_auto_precision_follows_the_cpu(monkeypatch, fast, expected):
    monkeypatch.setattr(precision, "fast_bf16_cpu", lambda: fast)
    assert precision.resolve_precision("auto", torch.device("cpu")) == expected


def test_explicit_precision_and_errors():
    cpu = torch.device("cpu")
    assert precision.resolve_precision("fp32", cpu) == "fp32"
    assert precision.resolve_precision("bf16", cpu) == "bf16"
    with pytest.raises(ActionbindError, match="fp16 is for CUDA"):
        precision.resolve_precision("fp16", cpu)
    with pytest.raises(ActionbindError, match="precision must be"):
        precision.resolve_precision("fp8", cpu)


def test_fast_bf16_means_amx_or_avx512_bf16(monkeypatch):
    for amx, bf16, want in ((True, False, True), (False, True, True), (False, False, False)):
        monkeypatch.setattr(precision, "cpu_features", lambda: {"amx_tile": amx, "avx512_bf16": bf16})
        assert precision.fast_bf16_cpu() is want


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error where CUDA is missing")
def test_cuda_device_without_cuda():
    assert precision.resolve_device("auto").type == "cpu"
    with pytest.raises(ActionbindError, match="CUDA is not available"):
        precision.resolve_device("cuda")


def test_autocast_and_compute_dtype():
    x = torch.randn(4, 4)
    with precision.autocast(torch.device("cpu"), "fp32"):
        assert precision.compute_dtype(x) == torch.float32 and (x @ x).dtype == torch.float32
    with precision.autocast(torch.device("cpu"), "bf16"):
        assert precision.compute_dtype(x) == torch.bfloat16 and (x @ x).dtype == torch.bfloat16
    assert precision.compute_dtype(x.double()) == torch.float64


def test_allocator_tuning_is_idempotent_and_can_be_turned_off(monkeypatch):
    first = precision.tune_cpu_allocator()
    assert precision.tune_cpu_allocator() == first
    monkeypatch.setattr(precision, "_allocator_tuning", None)
    monkeypatch.setenv("ACTIONBIND_MALLOC", "default")
    assert precision.tune_cpu_allocator() == "default"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc only")
@pytest.mark.parametrize("mode, expect", [("heap", "mmap_max=0 no_trim"),
                                          ("threshold", "mmap_threshold=32MiB trim_threshold=1GiB")])
def test_allocator_modes(monkeypatch, mode, expect):
    monkeypatch.setattr(precision, "_allocator_tuning", None)
    monkeypatch.setenv("ACTIONBIND_MALLOC", mode)
    assert expect in precision.tune_cpu_allocator()
    big = torch.ones(64 << 20, dtype=torch.uint8)      # above any mmap threshold: served either way
    assert int(big.sum()) == 64 << 20


def test_allocator_mode_is_checked(monkeypatch):
    monkeypatch.setattr(precision, "_allocator_tuning", None)
    monkeypatch.setenv("ACTIONBIND_MALLOC", "jemalloc")
    with pytest.raises(ActionbindError, match="ACTIONBIND_MALLOC must be one of heap, threshold, default"):
        precision.tune_cpu_allocator()


def test_allocator_tuning_for_a_device_and_its_report(monkeypatch):
    monkeypatch.setattr(precision, "_allocator_tuning", None)
    monkeypatch.setenv("ACTIONBIND_MALLOC", "jemalloc")     # a call that tunes would raise
    assert precision.cpu_allocator_tuning() == "default"   # nothing has run: glibc as it was
    assert precision.tune_cpu_allocator_for("meta") == "default"   # not the CPU: left alone
    if not torch.cuda.is_available():
        assert precision.tune_cpu_allocator_for("cuda") == "default"   # unusable: the work reports it
    assert precision._allocator_tuning is None
    with pytest.raises(ActionbindError, match="ACTIONBIND_MALLOC"):
        precision.tune_cpu_allocator_for("cpu")
    monkeypatch.setenv("ACTIONBIND_MALLOC", "default")
    assert precision.tune_cpu_allocator_for(None) == "default" == precision.cpu_allocator_tuning()
    assert precision._allocator_tuning == "default"


def test_cpu_model_reads_cpuinfo_and_falls_back(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\nflags\t: fpu\n")
    assert precision.cpu_model(str(info)) == "AMD EPYC 7B13"
    fallback = precision.cpu_model(str(tmp_path / "missing"))
    assert isinstance(fallback, str) and fallback
