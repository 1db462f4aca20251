"""The paper's experiments in simulation: runners, analysis and reports (``ilosa experiment``)."""
