"""Evaluation reports comparing learned and classical methods (issue 7)."""
