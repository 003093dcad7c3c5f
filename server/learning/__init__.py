"""PAnDR's learning package: pure torch, no FastAPI, no SQL.

Arrays and configs in, modules and metrics out. One module per idea of the paper; the
map from each equation to its function is docs/learner.md.

Import from the modules (`from server.learning.trainer import train`): the package itself
imports nothing, so that reading a preset or a config (`server.learning.presets`) does not
import torch, and the server starts without it.
"""
