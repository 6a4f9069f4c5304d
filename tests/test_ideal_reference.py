"""The ideal simulator is a fixed reference: the recorded seeded runs come out bit for bit
the same (tools/ideal_reference.py; tests/golden/ideal_reference.json)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("ideal_reference", ROOT / "tools/ideal_reference.py")
ideal_reference = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ideal_reference)


# Only a CPU without the AVX-512 of OpenBLAS's recorded kernels cannot reproduce the bits
# (tools/ideal_reference.py); the reason is the skip's.
needs_recorded_kernels = pytest.mark.skipif(
    bool(ideal_reference.unreproducible()), reason=ideal_reference.unreproducible() or "-"
)


@needs_recorded_kernels
def test_short_ideal_runs_are_bit_for_bit_the_recorded_ones() -> None:
    assert ideal_reference.check() == []


@pytest.mark.full
@needs_recorded_kernels
def test_the_main_job_on_the_ideal_simulator_is_bit_for_bit_the_recorded_one() -> None:
    assert ideal_reference.check(list(ideal_reference.FULL_CASES), full=True) == []


def test_a_cpu_without_the_recorded_kernels_avx512_is_named(tmp_path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse4_2 avx2 fma avx512f\n")
    why = ideal_reference.unreproducible(info)
    assert "SkylakeX" in why and "avx512cd, avx512bw, avx512dq, avx512vl" in why
    info.write_text("flags\t: " + " ".join(ideal_reference.BLAS_CORE_CPU_FLAGS) + "\n")
    assert ideal_reference.unreproducible(info) == ""
    assert "no /proc/cpuinfo flags" in ideal_reference.unreproducible(tmp_path / "none")


def test_a_failing_child_run_is_an_error_with_its_reason() -> None:
    """The cases run in a child process (on OpenBLAS's recorded kernels); if it fails, the
    check fails with the child's own message, never with a partial record."""
    with pytest.raises(RuntimeError, match="unknown cases: no-such-case"):
        ideal_reference.run_cases({"no-such-case": []})


def test_a_changed_signal_is_reported_with_where_it_parts() -> None:
    """The comparison itself can fail: one changed sample is named with its row and time."""
    import copy
    import json

    golden = json.loads(ideal_reference.GOLDEN.read_text())
    name = next(iter(ideal_reference.CASES))
    want = golden[name]
    got = copy.deepcopy(want)
    got["truth_pose"]["sha256"] = "0" * 64
    row = got["truth_pose"]["samples"][3]
    row[1] = float.hex(float.fromhex(row[1]) + 1e-12)
    diffs = ideal_reference.compare(name, want, got)
    assert len(diffs) == 1 and "truth_pose differs" in diffs[0]
    assert f"row {3 * ideal_reference.SAMPLE_EVERY}" in diffs[0]
