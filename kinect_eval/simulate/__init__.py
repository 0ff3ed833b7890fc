"""Simulated sessions of a protocol, in the real file formats, with ground truth."""
