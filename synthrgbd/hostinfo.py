"""What this machine computes with: CPU model and ISA, numpy's SIMD kernels, Embree's packet width.

Generated sets record :func:`platform_tag` in their manifest so that a frame that differs between two
machines (a Ray cluster with mixed CPUs) can be traced to the CPU paths that made it;
``docs/reproducibility.md`` says which outputs may differ between such paths and by how much.
Benchmarks print :func:`describe` beside their figures.
"""

from __future__ import annotations

import os
import platform
from functools import lru_cache


@lru_cache(maxsize=1)
def _cpuinfo() -> tuple[str, frozenset[str]]:
    """(model name, flags) from /proc/cpuinfo; ("", {}) where there is none."""
    model, flags = "", frozenset()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "Model", "CPU part") and not model:
                    model = value.strip()
                elif key in ("flags", "Features") and not flags:
                    flags = frozenset(value.split())
                if model and flags:
                    break
    except OSError:
        pass
    return model, flags


def cpu_model() -> str:
    """The CPU's model name, e.g. "AMD EPYC 7B13" (platform.processor() where /proc has none)."""
    return _cpuinfo()[0] or platform.processor() or platform.machine()


def cpu_isa() -> str:
    """The widest x86-64 SIMD level the CPU has: "avx512", "avx2" (AVX2 + FMA), "avx", "sse4.2",
    "sse2"; on other machines the architecture ("aarch64", ...)."""
    machine = platform.machine().lower()
    if machine not in ("x86_64", "amd64", "i686", "i386"):
        return machine
    flags = _cpuinfo()[1]
    if not flags:  # no /proc/cpuinfo: ask numpy, which reads CPUID itself
        feats = numpy_cpu_features()
        flags = frozenset(k.lower() for k, v in feats.items() if v)
        flags |= {"sse4_2"} if feats.get("SSE42") else set()
        flags |= {"fma"} if feats.get("FMA3") else set()
    if "avx512f" in flags:
        return "avx512"
    if "avx2" in flags and "fma" in flags:
        return "avx2"
    if "avx" in flags:
        return "avx"
    if "sse4_2" in flags:
        return "sse4.2"
    return "sse2"


def numpy_cpu_features() -> dict[str, bool]:
    """numpy's view of the CPU features (after ``NPY_DISABLE_CPU_FEATURES``)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core._multiarray_umath import __cpu_features__ as feats
    return {k: bool(v) for k, v in feats.items()}


def numpy_simd() -> list[str]:
    """The dispatched SIMD targets numpy uses on this CPU (e.g. ["X86_V3"]; [] = baseline only)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__ as dispatch
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core._multiarray_umath import __cpu_dispatch__ as dispatch
    feats = numpy_cpu_features()
    return [d for d in dispatch if feats.get(d, False)]


@lru_cache(maxsize=1)
def _embree() -> dict:
    try:
        from .embree_packets import PacketScene, device_config

        ps = PacketScene([[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]], config=device_config())
        try:
            return {"embree_isa": ps.isa(), "packet": list(ps.packet)}
        finally:
            ps.close()
    except Exception as exc:  # the tag must never stop a run: say why it is missing
        return {"embree_isa": None, "packet": None, "embree_error": f"{type(exc).__name__}: {exc}"}


def platform_tag(embree: bool = True) -> dict:
    """A small JSON-able record of the CPU paths this process computes with.

    Returns
    -------
    dict
        ``machine``, ``cpu`` (model name), ``cpu_isa``, ``numpy`` (version), ``numpy_simd`` (the
        dispatched targets in use), ``npy_disable_cpu_features`` and ``openblas_coretype`` (the
        environment switches, "" when unset) and, with ``embree``, ``embree_isa`` and ``packet``
        (what the raycast renderer traces with).
    """
    import numpy as np

    tag = {
        "machine": platform.machine(),
        "cpu": cpu_model(),
        "cpu_isa": cpu_isa(),
        "numpy": np.__version__,
        "numpy_simd": numpy_simd(),
        "npy_disable_cpu_features": os.environ.get("NPY_DISABLE_CPU_FEATURES", ""),
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE", ""),
        "embree_isa_cap": os.environ.get("SYNTHRGBD_EMBREE_ISA", ""),
    }
    if embree:
        tag.update(_embree())
    return tag


def describe() -> str:
    """One line for benchmark output: CPU model, ISA, numpy SIMD, Embree packet."""
    t = platform_tag()
    packet = "x".join(str(v) for v in t["packet"]) if t.get("packet") else "n/a"
    return (f"CPU {t['cpu']} ({t['cpu_isa']}, {os.cpu_count()} logical cores); numpy {t['numpy']} SIMD "
            f"{'+'.join(t['numpy_simd']) or 'baseline'}; Embree {t['embree_isa']} kernels, packet {packet}")


__all__ = ["cpu_isa", "cpu_model", "describe", "numpy_cpu_features", "numpy_simd", "platform_tag"]
