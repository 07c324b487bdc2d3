"""Tools around a run: the recorder, recordings, and their analysis."""
