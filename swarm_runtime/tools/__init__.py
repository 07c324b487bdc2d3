"""The tools around a run: the recorder, recordings (MCAP), their analysis by replay, the
Foxglove scene and layout, and the live Rerun and Foxglove views."""
