"""matplotlib for the commands that write figures (diagram, report, sweep plots)."""

from __future__ import annotations

from typing import Any

from rover_hil import early_signals


def pyplot() -> Any:
    """matplotlib.pyplot on its file-only Agg backend (no display needed), imported with
    signals held: matplotlib brings C extensions (early_signals.held)."""
    with early_signals.held():
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    return plt
