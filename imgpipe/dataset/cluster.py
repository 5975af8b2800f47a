"""Processing a run's shots on a dask.distributed cluster (``imgpipe process RUN --scheduler tcp://HOST:PORT``).

:func:`get_cluster` connects to a running scheduler and returns a
:class:`ClusterPool`, which :func:`imgpipe.dataset.batch.process_run` uses in
place of the local worker pool: each :class:`~imgpipe.dataset.shot.ShotTask`
(sent through :func:`~imgpipe.dataset.shot.submit_shot`, as to the local
pool) becomes one dask task running the one worker function,
:func:`~imgpipe.dataset.shot.run_shot`, and its
:class:`~imgpipe.dataset.records.ShotRecord` comes back to the client, which
alone writes ``manifest.csv``. Outputs are written by the workers, atomically,
to the same paths as local processing: every worker needs imgpipe at the
client's version and the workspace at the same path (README, "Processing on a
cluster").

A worker that dies has its shots re-run on another one by the scheduler; the
atomic write means a shot done twice leaves one complete output, and its one
record is the one the client received. A worker that cannot import imgpipe, or
cannot read the run's files, does not die: the task returns why, and the shot
is quarantined with that reason while the batch goes on. For that, the task
function travels by value (cloudpickle) and imports imgpipe only once it runs
on the worker: a worker, or the scheduler, that cannot import imgpipe could not
even unpickle a task that names it, and dask drops such a worker's connection;
the ShotTask itself travels as pickled bytes, unpickled once imgpipe imports.

dask and distributed are the ``dask`` extra, imported on first use.
"""

from __future__ import annotations

import atexit
import importlib
import importlib.util
import pickle
import socket
import threading
import time
import uuid
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any, Callable
from urllib.parse import urlsplit

from imgpipe import __version__
from imgpipe.dataset.records import ShotRecord, Status
from imgpipe.errors import ConfigError
from imgpipe.extras import missing_extra

if TYPE_CHECKING:  # the task's type only: imgpipe.dataset.shot is the batch's, this module is below it
    from imgpipe.dataset.shot import ShotTask

__all__ = ["CONNECT_TIMEOUT_S", "ClusterError", "ClusterPool", "get_cluster", "close_cluster", "check_address"]

#: How long a scheduler has to answer (s): the TCP connect and the start of dask's handshake, then the
#: client's connection, all within this one deadline. A scheduler on the plant network answers in
#: milliseconds. A command whose scheduler does not answer fails in about this plus its own start-up
#: (1.3 to 2.5 s measured on the 2-core machine, quiet to loaded), and right after its start-up when refused.
CONNECT_TIMEOUT_S = 3.0

_SCHEMES = ("tcp", "tls")


class ClusterError(ConfigError):
    """The scheduler address is malformed or nothing answers there (bad input: exit 2). One line."""


def check_address(address: str) -> str:
    """``address`` as dask takes it, checked: ``tcp://HOST:PORT`` or ``tls://HOST:PORT``.

    Raises
    ------
    ClusterError : anything else (one line saying what is expected).
    """
    try:
        u = urlsplit(address)
        port = u.port
    except ValueError:
        port, u = None, None
    if u is None or u.scheme not in _SCHEMES or not u.hostname or port is None or u.path not in ("", "/") or u.query:
        raise ClusterError(f"--scheduler {address!r}: expected tcp://HOST:PORT (or tls://HOST:PORT), e.g. tcp://10.0.0.5:8786")
    return f"{u.scheme}://{u.netloc}"


def _distributed():
    try:
        import distributed  # heavy optional third-party library: only for --scheduler
    except ImportError as e:
        raise missing_extra("dask", e, what="imgpipe process --scheduler (a dask cluster)") from None
    return distributed


# --------------------------------------------------------------------------- on the worker


def _on_worker(function: tuple[str, str], payload: bytes, files: tuple, client_version: str) -> Any:
    """Run one shot on a dask worker: the shot's ShotRecord, or a one-line reason (str) it could not run here.

    ``payload``: the pickled :class:`~imgpipe.dataset.shot.ShotTask`, unpickled only once imgpipe
    is known to import; ``files``: ``(path, writable, what)`` the task reads or writes, checked first.
    Pickled by value (see the module docstring): it must name nothing of imgpipe at module level and
    import it only here, so that a worker without imgpipe gets far enough to say so.
    """
    import importlib as _importlib  # by value: its globals do not travel, so imports are local
    import os as _os
    import pickle as _pickle

    try:
        where = _importlib.import_module("distributed").get_worker().address
    except (ImportError, ValueError):
        where = "a dask worker"
    module, name = function
    try:
        imgpipe = _importlib.import_module("imgpipe")
        fn = getattr(_importlib.import_module(module), name)
    except ImportError as e:
        return (f"worker {where}: cannot import imgpipe ({e}); install imgpipe {client_version} on every worker "
                f"(pip install 'imgpipe=={client_version}')")
    if imgpipe.__version__ != client_version:
        return (f"worker {where}: has imgpipe {imgpipe.__version__}, the client {client_version}; "
                f"install the same version on every worker")
    for path, writable, what in files:
        need = _os.W_OK | _os.X_OK if writable else (_os.R_OK | _os.X_OK if what == "masks folder" else _os.R_OK)
        if what == "masks folder" and not _os.path.exists(path):
            continue  # a part may have no masks folder; the shot itself says so if it needs one
        if not _os.access(path, need):
            problem = "not found" if not _os.path.exists(path) else ("not writable" if writable else "not readable")
            return (f"worker {where}: {path}: {what} {problem} there; every worker needs the workspace and the "
                    f"dataset at the same path as the client (e.g. the cell's NAS mounted at the same place)")
    try:
        _importlib.import_module("cv2").setNumThreads(1)  # one task is one core, as in the local pool
        return fn(_pickle.loads(payload))
    except (OSError, ValueError, _pickle.UnpicklingError) as e:  # ConfigError is a ValueError
        return f"worker {where}: {type(e).__name__}: {e}"


def _by_value(fn: Callable) -> Any:
    """``fn`` as an object that pickles by value (cloudpickle) even though it is importable by name."""
    import cloudpickle  # comes with distributed (the dask extra)

    module = importlib.import_module(fn.__module__)
    cloudpickle.register_pickle_by_value(module)
    try:
        payload = cloudpickle.dumps(fn)
    finally:
        cloudpickle.unregister_pickle_by_value(module)
    return _PickledFunction(payload)


class _PickledFunction:
    # Unpickles to the function itself: the scheduler and workers load it with cloudpickle alone.
    def __init__(self, payload: bytes) -> None:
        self.payload = payload

    def __call__(self, *args: Any) -> Any:  # dask checks callable(); where it runs, it is the function already
        import cloudpickle  # comes with distributed (the dask extra)

        return cloudpickle.loads(self.payload)(*args)

    def __reduce__(self):
        import cloudpickle  # comes with distributed (the dask extra)

        return (cloudpickle.loads, (self.payload,))


# --------------------------------------------------------------------------- on the client


class _ShotFuture(Future):
    """A concurrent.futures future of one shot's record, settled from its dask future."""

    def __init__(self, dask_future) -> None:
        super().__init__()
        self.dask_future = dask_future

    def cancel(self) -> bool:
        self.dask_future.cancel()
        return super().cancel()


def _quarantined(task: ShotTask, reason: str) -> ShotRecord:
    return ShotRecord(file=task.shot.name, region=task.region, status=Status.QUARANTINED, reason=" ".join(str(reason).split()))


def _files(task: ShotTask) -> tuple[tuple[str, bool, str], ...]:
    # what the worker reads and writes, in the order a missing one is reported: (path, writable, what)
    files = [(str(task.shot), False, "shot"), (str(task.part.source), False, "part definition"),
             (str(task.part.masks_dir), False, "masks folder")]
    if task.out_path is not None:
        files.append((str(task.out_path.parent), True, "dataset folder"))
    return tuple(files)


class ClusterPool:
    """A dask.distributed client used as :func:`process_run`'s worker pool.

    :meth:`submit` takes the worker function and a
    :class:`~imgpipe.dataset.shot.ShotTask` (as
    :func:`~imgpipe.dataset.shot.submit_shot` gives them) and returns a :class:`concurrent.futures.Future` that settles, as the dask task
    finishes, to the shot's :class:`ShotRecord`: a failure on the worker (the
    package or the files missing there, a shot that killed workers) is a
    quarantined record with the reason, never an exception.
    """

    def __init__(self, client, address: str) -> None:
        self.client = client
        self.address = address
        self._entry = _by_value(_on_worker)

    def submit(self, fn: Callable[[ShotTask], ShotRecord], task: ShotTask) -> Future:
        key = f"imgpipe-shot-{task.shot.name}-{uuid.uuid4().hex[:12]}"
        # the task travels pickled: a worker (or the scheduler) without imgpipe could not unpickle it
        df = self.client.submit(self._entry, (fn.__module__, fn.__qualname__), pickle.dumps(task), _files(task),
                                __version__, key=key, pure=False)
        cf = _ShotFuture(df)
        df.add_done_callback(lambda d: _settle(cf, d, task))  # runs in a client thread, in completion order
        return cf

    def close(self) -> None:
        self.client.close()


def _settle(cf: _ShotFuture, df, task: ShotTask) -> None:
    if cf.cancelled():
        return
    try:
        got = df.result()
    except Exception as e:  # KilledWorker (the shot took 3 workers down), a lost scheduler...
        name = type(e).__name__
        got = f"dask task failed ({name}: {e}); re-run the same command to retry it"
    rec = got if isinstance(got, ShotRecord) else _quarantined(task, got)
    try:
        cf.set_result(rec)
    except Exception:  # cancelled meanwhile (Ctrl-C)
        pass


_clusters: dict[str, ClusterPool] = {}
_lock = threading.Lock()


def get_cluster(address: str, *, timeout_s: float = CONNECT_TIMEOUT_S) -> ClusterPool:
    """A connected :class:`ClusterPool` for the scheduler at ``address`` (kept for the next run in this process).

    Raises
    ------
    ClusterError : a malformed address, or no scheduler answered within ``timeout_s`` (s): refused,
        unreachable, or a peer that accepts and never speaks dask.
    MissingExtraError : dask is not installed (the ``dask`` extra).
    """
    address = check_address(address)
    with _lock:
        pool = _clusters.get(address)
        if pool is not None and pool.client.status == "running":
            return pool
        deadline = time.monotonic() + timeout_s
        if importlib.util.find_spec("distributed") is None:  # without importing it: that takes 0.8 s
            _distributed()  # raises the one line naming the extra
        _probe(address, timeout_s, deadline)  # before importing distributed: a refusal is told at once
        distributed = _distributed()
        got: list = []
        left = max(deadline - time.monotonic(), 0.1)

        def connect() -> None:
            try:
                got.append(distributed.Client(address, timeout=left, set_as_default=False))
            except BaseException as e:  # noqa: BLE001 - handed to the caller below
                got.append(e)

        # dask's own timeout covers the TCP connect, not a peer that accepts and then never speaks
        t = threading.Thread(target=connect, daemon=True, name="imgpipe-dask-connect")
        t.start()
        t.join(left + 0.5)
        if not got or isinstance(got[0], BaseException):
            why = _first_line(got[0]) if got else "connected, but no dask handshake"
            raise _no_scheduler(address, timeout_s, why)
        pool = _clusters[address] = ClusterPool(got[0], address)
        return pool


def _no_scheduler(address: str, timeout_s: float, why: str, *, at_once: bool = False) -> ClusterError:
    within = "" if at_once else f" within {timeout_s:g} s"
    return ClusterError(f"--scheduler {address}: no dask scheduler answered{within} ({why}); "
                        "start one there (dask scheduler) or check the address and the firewall")


def _probe(address: str, timeout_s: float, deadline: float) -> None:
    """Raise :class:`ClusterError` unless something accepts at ``address`` and, over plain TCP, starts
    dask's handshake (a scheduler sends its handshake first, as soon as it accepts) before ``deadline``
    (``time.monotonic()``). dask itself retries a refused connection until its timeout, as for a
    scheduler still starting, and waits for a handshake without any."""
    u = urlsplit(address)
    try:
        sock = socket.create_connection((u.hostname, u.port), timeout=max(deadline - time.monotonic(), 0.01))
    except ConnectionRefusedError:
        raise _no_scheduler(address, timeout_s, "connection refused", at_once=True) from None
    except socket.gaierror as e:
        raise _no_scheduler(address, timeout_s, f"unknown host: {e.strerror}", at_once=True) from None
    except TimeoutError:
        raise _no_scheduler(address, timeout_s, "no answer to the connection") from None
    except OSError as e:
        raise _no_scheduler(address, timeout_s, e.strerror or type(e).__name__, at_once=True) from None
    with sock:
        if u.scheme != "tcp":
            return  # TLS: the server waits for the client's hello; dask's own timeout covers that handshake
        try:
            sock.settimeout(max(deadline - time.monotonic(), 0.01))
            first = sock.recv(1)
        except TimeoutError:
            raise _no_scheduler(address, timeout_s, "connected, but no dask handshake") from None
        except OSError as e:
            raise _no_scheduler(address, timeout_s, f"connected, then {e.strerror or type(e).__name__}") from None
        if not first:
            raise _no_scheduler(address, timeout_s, "connected, but the peer closed the connection: not a dask scheduler",
                                at_once=True)


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def close_cluster() -> None:
    """Close every kept client (the scheduler and workers keep running)."""
    with _lock:
        while _clusters:
            _, pool = _clusters.popitem()
            try:
                pool.close()
            except Exception:
                pass


atexit.register(close_cluster)
