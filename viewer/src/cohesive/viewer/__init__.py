"""Observation without participation: the viewer, the recorder and trial reports subscribe only."""
