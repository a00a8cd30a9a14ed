"""Logging bridges: observers of the replay that write MCAP (Foxglove) and RRD (rerun) logs.

- ``tools.logs.observer``: the hook protocol (``Observer`` base, ``MultiObserver`` fan-out).
- ``tools.logs.mcap_io``: ``McapRunWriter``, ``read_run`` -> ``RunLog``, ``recording_from_run``.
- ``tools.logs.rerun_io``: ``RerunRunWriter`` (explicit ``rr.RecordingStream`` and blueprint).
- ``tools.logs.schemas``: the JSON schemas of the MCAP channels.
- ``tools.logs.mcap_write``: ``ChunkedMcapWriter``, the MCAP file writer with a bulk message path.

Imports are lazy: ``import tools.logs`` loads neither mcap nor rerun.
"""
from __future__ import annotations

__all__ = ["Observer", "MultiObserver", "McapRunWriter", "read_run", "recording_from_run", "RerunRunWriter"]


def __getattr__(name: str):
    if name in ("Observer", "MultiObserver"):
        from tools.logs import observer

        return getattr(observer, name)
    if name in ("McapRunWriter", "read_run", "recording_from_run", "RunLog"):
        from tools.logs import mcap_io

        return getattr(mcap_io, name)
    if name == "RerunRunWriter":
        from tools.logs import rerun_io

        return rerun_io.RerunRunWriter
    raise AttributeError(f"module 'tools.logs' has no attribute {name!r}")
