"""MCAP recordings of runs: the recorder, the reader, recovery and the python-can plugin.

Import the parts from their modules (``bench.recording.writer.Recorder``,
``bench.recording.reader.Recording``); the package itself imports nothing, so its
modules can import each other (``from bench.recording import schemas``) without a
cycle through it.
"""
