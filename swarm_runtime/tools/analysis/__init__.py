"""The analysis of a recording (``swarm analyze``): replay.py replays the recorded run
against the design's bounds (``analyze``), records.py holds what it finds as typed records
(analysis.json), figures.py draws them and page.py writes the HTML report."""

from .records import (Analysis, BrokenBound, Decision, EstimateAnalysis,  # noqa: F401
                      FaultAnalysis, TaskAnalysis)
from .replay import analyze  # noqa: F401
