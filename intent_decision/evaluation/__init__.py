"""Evaluation: metrics (success, efficiency, safety), the harness and episode rendering."""

from intent_decision.evaluation.metrics import EpisodeResult, summarize, table_row

__all__ = ["EpisodeResult", "summarize", "table_row"]
