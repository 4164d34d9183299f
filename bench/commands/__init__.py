"""One module per ``bench`` sub-command; each exposes a click command named ``command``.

Modules here are imported only when their command is listed or run, so they
keep heavy imports (numpy, matplotlib, numba, mcap) inside the command body.
"""
