"""Evaluation: metrics, baselines, the evaluation runner and its report."""

# Seeds per stochastic method by default: each copies the lead under its own lambda phase, and
# MFID's halves need about six phases to be steady on two takes (docs/design.md, MFID over lambda).
SAMPLES = 6
