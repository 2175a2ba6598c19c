"""Logs: the MCAP recorder and writer, and the tools that read logs (info, resim, replay, plot, recover)."""
