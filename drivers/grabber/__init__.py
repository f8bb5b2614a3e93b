"""Frame grabbers: one interface, backends chosen by name and imported only when chosen.

Quick use::

    from drivers.grabber import open_grabber

    with open_grabber("opencv", device="/dev/video0") as g:
        frame = g.grab(timeout_s=1.0)          # Frame: grey image, timestamps, drops, pose

Backends (``BACKENDS``): ``opencv`` (any device OpenCV's VideoCapture opens: V4L2 index or
path, URL, video file), ``sim`` (an injected ``render(now) -> (image, T_R_P | None,
depth_mm | None)`` at a frame rate), ``sequence`` (replay of a PLUS ``.igs.mha`` recording).
A missing optional dependency of one backend fails only for who asks for that backend, as in
python-can's ``can/interfaces/__init__.py``.
"""

from __future__ import annotations

import importlib
from typing import Any

from drivers.grabber.base import Frame, FrameGrabber, GrabberStats, RawFrame
from drivers.grabber.errors import (
    GrabberClosedError,
    GrabberEndOfStream,
    GrabberError,
    GrabberInitError,
    GrabberOperationError,
    GrabberTimeoutError,
)

#: backend name -> (module, class); the module is imported only when the backend is chosen.
BACKENDS: dict[str, tuple[str, str]] = {
    "opencv": ("drivers.grabber.opencv", "OpenCVGrabber"),
    "sim": ("drivers.grabber.sim", "SimGrabber"),
    "sequence": ("drivers.grabber.sequence", "SequenceGrabber"),
}


def grabber_class(backend: str) -> type[FrameGrabber]:
    """The grabber class of a backend name, importing its module now."""
    try:
        module_name, class_name = BACKENDS[backend]
    except KeyError:
        raise GrabberInitError(f"unknown frame-grabber backend {backend!r}; "
                               f"known: {', '.join(sorted(BACKENDS))}") from None
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise GrabberInitError(f"frame-grabber backend {backend!r} cannot be imported: "
                               f"{exc}") from exc
    cls = getattr(module, class_name)
    if not (isinstance(cls, type) and issubclass(cls, FrameGrabber)):
        raise GrabberInitError(f"{module_name}.{class_name} is not a FrameGrabber")
    return cls


def open_grabber(backend: str, /, **kwargs: Any) -> FrameGrabber:
    """A new (not yet started) grabber of ``backend``; ``kwargs`` go to its constructor.

    Use it in a ``with`` block (which starts and closes it) or call ``start()``/``close()``.
    """
    return grabber_class(backend)(**kwargs)


__all__ = [
    "BACKENDS",
    "Frame",
    "FrameGrabber",
    "GrabberClosedError",
    "GrabberEndOfStream",
    "GrabberError",
    "GrabberInitError",
    "GrabberOperationError",
    "GrabberStats",
    "GrabberTimeoutError",
    "RawFrame",
    "grabber_class",
    "open_grabber",
]
