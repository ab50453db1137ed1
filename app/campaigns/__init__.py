"""Campaigns: named lists of experiments the server's queue runs in order, unattended (model, store, summary)."""
