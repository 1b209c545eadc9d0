"""Baseline fault detectors that users would compare jtfdi with (see the campaign)."""
