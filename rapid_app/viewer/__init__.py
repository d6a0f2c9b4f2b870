"""Viser web viewer (``rapid-app view``): scenes, ESDF slices, trajectories, episode replay.

Importing this package is cheap; viser is imported only when a :class:`Viewer` starts
(it is the ``viewer`` extra), so the rest of rapid_app never needs it.
"""

from __future__ import annotations


def have_viser() -> bool:
    """True when the optional ``viser`` package can be imported."""
    import importlib.util

    return importlib.util.find_spec("viser") is not None


def Viewer(*args, **kwargs):  # noqa: N802 - a class-like factory that defers the import
    from .app import Viewer as _Viewer

    return _Viewer(*args, **kwargs)
