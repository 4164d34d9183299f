"""MCAP recordings of runs: the recorder, the reader, recovery and the python-can plugin.

Import the parts from their modules (``bench.recording.writer.Recorder``,
``bench.recording.reader.Recording``); the names below are re-exported lazily
so importing the package stays cheap.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Recorder", "Recording"]


def __getattr__(name: str) -> Any:
    if name == "Recorder":
        from bench.recording.writer import Recorder

        return Recorder
    if name == "Recording":
        from bench.recording.reader import Recording

        return Recording
    raise AttributeError(name)
