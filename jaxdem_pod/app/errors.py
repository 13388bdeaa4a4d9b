"""Run errors that the command line reports in one line, with their own exit status."""
from __future__ import annotations

from pathlib import Path


class ExperimentBlewUp(RuntimeError):
    """A simulation of the experiment blew up (`dem.dynamics.SimulationBlowUp`, the cause); the
    results computed so far are in ``partial`` (the ``.incomplete.h5`` file)."""

    def __init__(self, error: Exception, partial: Path):
        super().__init__(f"{error}; partial results in {partial}")
        self.partial = Path(partial)
