"""Experiments: ``eahrl reproduce`` (the paper's comparison as units of training and
evaluation) and its report (tables, figures, ``report.md``)."""
