"""Metrics that score each module against ground truth (arrays in, numbers out).

One module per stage: ``detection``, ``segmentation``, ``labelling``, ``calibration``, ``reconstruction``.
Every metric has a test that feeds the truth and expects the perfect score, and one that feeds a known
perturbation and expects the known error.
"""
