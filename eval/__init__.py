"""Evaluation reports comparing learned and classical methods."""
