"""Closed-loop evaluation, metrics, reports and figures."""
