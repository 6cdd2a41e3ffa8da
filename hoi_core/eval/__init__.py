"""Evaluation: metrics (:mod:`hoi_core.eval.metrics`, the only metric code) and the published
protocols they are run under (:mod:`hoi_core.eval.protocols`)."""
