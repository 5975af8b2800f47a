"""Handing a camera's file over, and the caller-level retry policy: shared by every camera backend."""

from __future__ import annotations

import hashlib
import threading
import time
from pathlib import Path
from typing import Any, Callable, Optional

from imgpipe.camera.base import Camera, CameraError, Shot, ShotFile, ShotView
from imgpipe.imageio import atomic_write_bytes

__all__ = ["save_file", "capture_with_retries", "RETRYABLE", "RECONNECT"]

#: Fault codes worth another try after a pause (not claim, permission, focus, settings, mode, disk:
#: trying again cannot fix those).
RETRYABLE = frozenset({"busy", "usb", "timeout", "disconnect", "io"})
#: Fault codes after which the camera must be opened again first.
RECONNECT = frozenset({"usb", "disconnect"})


def save_file(path: Path, data: bytes | memoryview) -> ShotFile:
    """Hand a downloaded file over intact: temporary file, fsync, rename; sha256 of the same bytes.

    The hash runs in a second thread while the bytes are written (hashlib
    releases the GIL on large buffers), and large files are flushed to disk
    while they are written (:func:`imgpipe.imageio.atomic_write_bytes`), so a
    25 MB raw costs about one pass over it.
    """
    path = Path(path)
    h = hashlib.sha256()
    try:
        if len(data) > (1 << 20):
            t = threading.Thread(target=_hash_slices, args=(h, data))
            t.start()
            try:
                atomic_write_bytes(path, data)  # fsyncs the file and its folder entry
            finally:
                t.join()
        else:
            h.update(data)
            atomic_write_bytes(path, data)
    except OSError as e:  # disk full, folder not writable: retrying the camera cannot help
        raise CameraError("disk", f"cannot save the shot: {e}") from None
    return ShotFile(path=path, sha256=h.hexdigest(), size=len(data))


def _hash_slices(h: Any, data: bytes | memoryview, step: int = 1 << 20) -> None:
    # Slices stay in cache while hashed: about 15 % faster than one 25 MB update here.
    view = memoryview(data).cast("B")
    for off in range(0, len(view), step):
        h.update(view[off : off + step])


def capture_with_retries(
    camera: Camera,
    dest_dir: Path,
    stem: str,
    *,
    view: Optional[ShotView] = None,
    retries: int = 2,
    backoff_s: float = 1.0,
    on_fault: Optional[Callable[[CameraError, int], None]] = None,
    sleep: Callable[[float], None] = time.sleep,
) -> Shot:
    """``camera.capture`` with the caller-level retry policy.

    Backends already retry their own transient faults; what still comes out
    as busy / usb / timeout / disconnect / io is retried here ``retries``
    more times with exponential backoff, re-opening the camera after usb and
    disconnect. ``on_fault(error, attempt)`` sees every fault (to journal it).
    The returned shot's ``retries`` adds these attempts.
    """
    attempt = 0
    while True:
        try:
            shot = camera.capture(dest_dir, stem, view=view)
            shot.retries += attempt
            return shot
        except CameraError as e:
            if on_fault is not None:
                on_fault(e, attempt)
            if e.code not in RETRYABLE or attempt >= retries:
                raise
            sleep(backoff_s * (2**attempt))
            attempt += 1
            if e.code in RECONNECT:
                try:
                    camera.close()
                except CameraError:
                    pass
                camera.open()
