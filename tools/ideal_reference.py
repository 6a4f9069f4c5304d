#!/usr/bin/env python3
"""The simulator's `ideal` behaviour as a fixed reference: same seed, same result, bit for bit.

A set of short seeded drives on the built-in simulator (ideal profile) is run through the
command line, and every float the run produced in the signals below is reduced to a SHA-256
digest per signal (plus a few samples, so that a mismatch says where the runs part):

- the ground truth (pose, wheel slips, path errors from the truth),
- the estimator's exact input every sensor cycle (drive feedback, gyro, inclinometers, VO),
- the wheel targets the controller sent,
- the summary's error figures and exit reason.

`--write` records them in tests/golden/ideal_reference.json (only when a change is meant to
alter the ideal simulator, which an issue must ask for); `--check` (the default) runs the
cases again and reports every signal that differs. tests/test_ideal_reference.py calls
`check()`; `make test-full` also runs the full-length case.

The bits depend on the machine in one place: numpy's matmul runs in OpenBLAS, which picks
its kernels by CPU at load time, and their last bits differ (on an AMD EPYC, OpenBLAS's
default Zen kernels gave other last bits in the truth from the first sample; the ideal
simulator's sensors quantize them away, so the estimator's input was still the same). The
reference was recorded with OpenBLAS's SkylakeX kernels (an Intel Xeon with AVX-512), so
the cases always run in a child process with OPENBLAS_CORETYPE=SkylakeX, on any CPU that has
the AVX-512 those kernels use; on one without, `unreproducible()` says why.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden" / "ideal_reference.json"

# Flags every case gets: the ideal simulator profile, seeded, on simulated time.
COMMON: list[str] = ["--sim-profile", "ideal"]

# name -> drive arguments. Short runs (8-12 s of simulated time) keep the check fast; each
# starts the rover from rest so bring-up, the first plans and the slip build-up are covered.
CASES: dict[str, list[str]] = {
    "feedback-10deg": ["--mode", "feedback", "--slope", "10", "--duration", "12", "--seed", "0"],
    "merged-10deg": ["--mode", "merged", "--slope", "10", "--duration", "12", "--seed", "2"],
    "feedforward-dense": [
        "--mode",
        "feedforward",
        "--sim-soil",
        "toyoura-dense",
        "--duration",
        "12",
        "--seed",
        "0",
    ],
    "none-10deg": ["--mode", "none", "--duration", "8", "--seed", "0"],
    "arc-no-camera": [
        "--path",
        "arc",
        "--radius",
        "2",
        "--no-camera",
        "--duration",
        "12",
        "--seed",
        "1",
    ],
    "feedback-5deg": ["--mode", "feedback", "--slope", "5", "--duration", "8", "--seed", "4"],
}
# The README's main job, whole path: slow (about 30 s), run by `make test-full` only.
FULL_CASES: dict[str, list[str]] = {
    "feedback-full-path": ["--mode", "feedback", "--slope", "10", "--seed", "0"],
}

SAMPLE_EVERY = 50  # one sample in this many kept beside each digest (1 s of sensor cycles)

# OpenBLAS's kernels the reference was recorded with (see the module doc), and the CPU flags
# they need (OpenBLAS falls back to other kernels without them).
RECORDED_BLAS_CORE = "SkylakeX"
BLAS_CORE_CPU_FLAGS = ("avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl")


def unreproducible(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """Why this machine cannot reproduce the recorded bits ('' if it can)."""
    try:
        flags = next(
            set(line.split(":", 1)[1].split())
            for line in cpuinfo.read_text().splitlines()
            if line.startswith("flags")
        )
    except (OSError, StopIteration):
        return "no /proc/cpuinfo flags to tell whether OpenBLAS's recorded kernels can run"
    missing = [f for f in BLAS_CORE_CPU_FLAGS if f not in flags]
    if missing:
        return (
            f"the reference was recorded with OpenBLAS's {RECORDED_BLAS_CORE} kernels, which "
            f"need {', '.join(missing)}: this CPU lacks them"
        )
    return ""


def _series(run_dir: Path) -> dict[str, np.ndarray]:
    """The signals of one run as float64 arrays (one row per message)."""
    from rover_hil.telemetry.reader import read_run

    data = read_run(run_dir)

    def arr(topic: str, *keys: str) -> np.ndarray:
        t = data.topic(topic)
        if t is None:
            return np.zeros((0,))
        cols = [t.t_s.reshape(len(t), 1)]
        for k in keys:
            a = t.array(k)
            cols.append(a.reshape(len(t), -1))
        return np.hstack(cols).astype(np.float64)

    return {
        "truth_pose": arr(
            "/rover/ground_truth",
            "pose.position.x",
            "pose.position.y",
            "pose.orientation.z",
            "pose.orientation.w",
        ),
        "truth_slips": arr(
            "/truth/slips", "slip_ratio", "slip_angle_rad", "lateral_error_m", "heading_error_rad"
        ),
        "estimator_input": arr(
            "/estimator/input",
            "dt_s",
            "steering_rad",
            "wheel_rate_rad_s",
            "gyro_yaw_rate_rad_s",
            "roll_rad",
            "pitch_rad",
            "vo.dx_m",
            "vo.dy_m",
            "vo.dyaw_rad",
            "vo.confidence",
            "vo.span_s",
        ),
        "wheel_targets": arr("/wheels/targets", "steering_rad", "wheel_rate_rad_s"),
    }


def _digest(a: np.ndarray) -> str:
    # NaN has many bit patterns; one canonical NaN so that "missing" always hashes alike.
    b = np.where(np.isnan(a), np.nan, a).astype("<f8")
    return hashlib.sha256(b.tobytes() + str(b.shape).encode()).hexdigest()


def _figures(summary: dict[str, Any]) -> dict[str, Any]:
    out = {"exit_reason": summary.get("exit_reason"), "duration_s": summary.get("duration_s")}
    for key in ("distance_error_m", "orientation_error_deg"):
        out[key] = summary.get(key)
        out[f"estimated.{key}"] = (summary.get("estimated") or {}).get(key)
    return out


def run_case(
    name: str,
    args: list[str],
    workdir: Path,
    global_args: list[str] = (),  # type: ignore[assignment]
) -> dict[str, Any]:
    """One case in this process: drive it, reduce its signals to digests and samples.
    `global_args` go before `drive` (e.g. --set bus.interface=virtual); the record's
    `config_yaml` is the run's own config.yaml, for a caller that checks what ran."""
    from rover_hil.cli import main

    out = workdir / name
    argv = [*global_args, "drive", "--out", str(out), "--json", *COMMON, *args]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = main(argv)
    summary = json.loads((out / "summary.json").read_text())
    record: dict[str, Any] = {"args": args, "exit_code": code, "figures": _figures(summary)}
    record["config_yaml"] = (out / "config.yaml").read_text()
    for key, a in _series(out).items():
        record[key] = {
            "shape": list(a.shape),
            "sha256": _digest(a),
            "samples": [[float(v).hex() for v in row] for row in a[::SAMPLE_EVERY]],
        }
    return record


def run_cases(
    cases: dict[str, list[str]],
    global_args: list[str] = (),  # type: ignore[assignment]
) -> dict[str, Any]:
    """The cases' records, run in a child process on OpenBLAS's recorded kernels."""
    with tempfile.TemporaryDirectory(prefix="ideal-ref-") as tmp:
        result = Path(tmp) / "records.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--records-to", str(result)]
        cmd += [f"--global-arg={a}" for a in global_args]
        env = dict(os.environ, OPENBLAS_CORETYPE=RECORDED_BLAS_CORE)
        p = subprocess.run([*cmd, *cases], env=env, cwd=ROOT, capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(f"ideal reference child failed ({p.returncode}): {p.stderr[-2000:]}")
        return json.loads(result.read_text())


def _run_cases_here(cases: dict[str, list[str]], global_args: list[str]) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="ideal-ref-") as tmp:
        return {name: run_case(name, args, Path(tmp), global_args) for name, args in cases.items()}


def compare(name: str, want: dict[str, Any], got: dict[str, Any]) -> list[str]:
    """Every difference between a recorded and a new case, one line each."""
    diffs = []
    if want["args"] != got["args"]:
        diffs.append(f"{name}: arguments changed: {want['args']} -> {got['args']}")
    if want["exit_code"] != got["exit_code"]:
        diffs.append(f"{name}: exit code {want['exit_code']} -> {got['exit_code']}")
    if want["figures"] != got["figures"]:
        diffs.append(f"{name}: figures {want['figures']} -> {got['figures']}")
    for key, w in want.items():
        if not isinstance(w, dict) or "sha256" not in w:
            continue
        g = got.get(key)
        if g is None:
            diffs.append(f"{name}: {key} missing")
            continue
        if w["sha256"] == g["sha256"]:
            continue
        where = "shape " + f"{w['shape']} -> {g['shape']}" if w["shape"] != g["shape"] else ""
        for i, (rw, rg) in enumerate(zip(w["samples"], g["samples"], strict=False)):
            if rw != rg:
                where = (
                    f"first differing sample row {i * SAMPLE_EVERY} "
                    f"(t {float.fromhex(rw[0]):.2f} s)"
                )
                break
        diffs.append(f"{name}: {key} differs ({where or 'between the kept samples'})")
    return diffs


def check(
    names: list[str] | None = None,
    full: bool = False,
    global_args: list[str] = (),  # type: ignore[assignment]
) -> list[str]:
    """Run the recorded cases again; the list of differences (empty: bit for bit the same).
    `global_args`: see run_case (the records' other fields must still be the recorded ones)."""
    golden = json.loads(GOLDEN.read_text())
    cases = {**CASES, **(FULL_CASES if full else {})}
    if names:
        cases = {n: a for n, a in cases.items() if n in names}
    got = run_cases(cases, list(global_args))
    diffs = []
    for name in cases:
        if name not in golden:
            diffs.append(f"{name}: not recorded in {GOLDEN.relative_to(ROOT)}")
            continue
        diffs += compare(name, golden[name], got[name])
    return diffs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="record the reference (see docstring)")
    ap.add_argument("--full", action="store_true", help="also the full-path case (slow)")
    ap.add_argument("cases", nargs="*", help="only these cases")
    # The child of run_cases: the named cases' records into this file, run in this process.
    ap.add_argument("--records-to", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--global-arg", action="append", default=[], help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.records_to is not None:
        every = {**CASES, **FULL_CASES}
        unknown = [n for n in args.cases if n not in every]
        if unknown:
            ap.error(f"unknown cases: {', '.join(unknown)}")
        records = _run_cases_here({n: every[n] for n in args.cases}, args.global_arg)
        args.records_to.write_text(json.dumps(records))
        return 0
    why = unreproducible()
    if why:
        print(f"ideal reference: cannot be checked here: {why}", file=sys.stderr)
        return 2
    if args.write:
        cases = {**CASES, **FULL_CASES}
        if args.cases:
            cases = {n: a for n, a in cases.items() if n in args.cases}
        golden = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
        records = run_cases(cases)
        golden.update(
            {n: {k: v for k, v in r.items() if k != "config_yaml"} for n, r in records.items()}
        )
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(cases)} cases in {GOLDEN.relative_to(ROOT)}")
        return 0
    diffs = check(args.cases or None, full=args.full)
    for d in diffs:
        print(d)
    print("ideal reference: " + ("identical" if not diffs else f"{len(diffs)} differences"))
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
