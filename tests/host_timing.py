"""The one rule by which a real-time test decides whether to judge wall-clock timing: only
when the host gave the loop at least 90 % of its deadlines (counted as the runtime counts
them, rover_hil/runtime/outcome.missed_share). On a host too loaded for that, the tests check
what the run says of its own lateness instead (a suite beside another at load 14 overran
59 of 91 cycles)."""

from __future__ import annotations

from rover_hil.runtime.outcome import missed_share

KEPT_REAL_TIME = 0.10  # largest share of missed deadlines at which timing is still judged


def kept_real_time(overruns: int, cycles: int) -> bool:
    return missed_share(overruns, cycles) <= KEPT_REAL_TIME
