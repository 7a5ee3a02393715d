"""Outputs of a solve: files and the output directory, tables, report.json, plots, the
Foxglove MCAP, and the output worker that renders the slow ones in parallel."""
