"""A stand-in for ur_rtde: RTDEControlInterface, RTDEReceiveInterface, DashboardClient.

Same class and method names and signatures as ur_rtde 1.6, and the behaviours the
backend relies on, read from ur_rtde's sources (src/rtde_control_interface.cpp,
src/rtde_receive_interface.cpp, src/dashboard_client.cpp, scripts/rtde_control.script):

- constructors raise RuntimeError when the host is unreachable; the control interface
  raises "ur_rtde: Please enable remote control on the robot!" in local mode, but asks
  only from PolyScope 5.6 on (below it the dashboard cannot say); it stops any program
  running on the controller, then uploads its control script;
- every command goes through ``sendCommand``: it returns False when the control script
  is not running (runtime state STOPPED) or a protective / emergency stop ends it; when
  the socket fails it calls ``reconnect()`` itself and re-sends the same command, and
  only a failing reconnect raises (RuntimeError);
- ``reconnect()``, ``reuploadScript()`` and the path form of ``moveJ`` upload the control
  script again; URScript's ``set_tcp`` holds for the running program only, so each
  upload starts with the pendant's (installation) TCP;
- the control interface's receive thread reconnects by itself after a drop (and so
  re-uploads the script, which stops a move in flight); the receive interface does not:
  ``isConnected()`` stays False until ``reconnect()``; its reads keep the last values;
- ``moveJ``/``moveL`` check speed and acceleration (verifyValueIsWithin: std::range_error,
  ValueError in Python); asynchronous moves report through ``getAsyncOperationProgress()``
  (>= 0 running, < 0 finished; a script ended by a stop leaves the last value);
- the path form of ``moveJ`` waits for the re-uploaded script with no timeout;
- DashboardClient.connect returns without raising when it fails (only ``isConnected()``
  tells); after a drop its socket is broken for good (calls raise) until ``connect()``;
  ``isInRemoteControl()`` is False, with a warning, below PolyScope 5.6; ``programState()``
  returns the server's reply as it came ("STOPPED <unnamed>", "PLAYING /programs/x.urp").

One :class:`FakeController` holds the robot's state; ``controller.rtde`` is the object
passed as ``rtde=`` (attributes named like the three ur_rtde classes). Every call is
logged in ``controller.calls`` as ``(interface, method, args)``; what the library does
by itself is logged under the interface ``"library"``.
"""

from __future__ import annotations

import sys
import threading
from types import SimpleNamespace
from typing import Any, Optional

import numpy as np

from imgpipe.robot import kinematics as K

HOME = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]
# ur_rtde_constants: UR_JOINT_VELOCITY_MAX etc.
UR_JOINT_VELOCITY_MAX, UR_JOINT_ACCELERATION_MAX = 3.14, 40.0
UR_TOOL_VELOCITY_MAX, UR_TOOL_ACCELERATION_MAX = 3.0, 150.0
UR_BLEND_MAX = 2.0


def _within(value: float, lo: float, hi: float) -> None:
    # rtde_control_interface.cpp, verifyValueIsWithin: std::range_error -> ValueError through pybind11.
    if value != value:
        raise ValueError("The value is considered NaN")
    if not (lo <= value <= hi):
        raise ValueError(f"The value is not within [{lo:g};{hi:g}]")


class FakeController:
    """The simulated controller behind the three interfaces.

    Fault injection (0-based motion indices, counting moveJ/moveL calls and path waypoints):
    ``protective_stop_on`` (the arm halts halfway, the script stops), ``drop_on`` (the
    link drops as the command is sent: ur_rtde reconnects and re-sends it itself),
    ``drop_during`` (the link drops mid-move: the control thread reconnects and re-uploads
    its script, the arm stops halfway, the receive link stays down), ``refuse_on``
    (sendCommand returns False, nothing moves), ``short_on`` (arrives 0.01 rad short),
    ``stall_on`` (the move never finishes). ``progress_lag``: polls after an asynchronous
    command that still read "finished" (default 1). ``reconnect_failures``: the next n reconnects
    fail (the library's own too). ``script_start``: an Event the uploaded script waits on
    before it runs in the path form of moveJ (None: it runs at once).
    """

    def __init__(self, q: Optional[list[float]] = None, *, reachable: bool = True, remote: bool = True,
                 polyscope: str = "5.11.1.108318", pendant_tcp: Optional[list[float]] = None):
        self.q = list(q or HOME)
        #: The active TCP (the running program's); the pendant's installation TCP applies after each upload.
        self.tcp_offset = [0.0] * 6
        self.pendant_tcp = None if pendant_tcp is None else list(pendant_tcp)
        self.reachable = reachable
        self.remote = remote
        self.polyscope = polyscope
        self.link = True  # the control interface's RTDE socket
        self.recv_link = True  # the receive interface's RTDE socket
        self.dashboard_up = True  # port 29999 answers
        self.epoch = 0  # network drops so far: a dashboard socket from an older epoch is broken
        self.safety_mode = 1
        self.robot_mode = 7
        self.program_running = False  # ur_rtde's control script
        self.user_program = False  # a PolyScope program (the control interface's constructor stops it)
        self.loaded_program = "<unnamed>"  # what the dashboard's programState names
        self.teach = False
        self.moves = 0
        self.uploads = 0
        self.pending: Optional[dict] = None
        self.protective_stop_on: set[int] = set()
        self.drop_on: set[int] = set()
        self.drop_during: set[int] = set()
        self.refuse_on: set[int] = set()
        self.short_on: set[int] = set()
        self.stall_on: set[int] = set()
        self.reconnect_failures = 0
        self.script_start: Optional[threading.Event] = None
        #: Polls after an asynchronous command that still read the previous operation's "finished"
        #: (rtde_control.script: move_thread signals its start only once the thread runs).
        self.progress_lag = 1
        self.calls: list[tuple[str, str, tuple]] = []
        self.rtde = SimpleNamespace(
            RTDEControlInterface=lambda *a, **k: RTDEControlInterface(self, *a, **k),
            RTDEReceiveInterface=lambda *a, **k: RTDEReceiveInterface(self, *a, **k),
            DashboardClient=lambda *a, **k: DashboardClient(self, *a, **k),
        )

    # -- helpers for tests
    def motion_calls(self) -> list[tuple[str, str, tuple]]:
        return [c for c in self.calls if c[0] != "library" and c[1] in ("moveJ", "moveL", "moveJ_IK", "moveL_FK", "movePath", "speedJ", "servoJ")]

    def library(self, name: str) -> list[tuple[str, str, tuple]]:
        """What ur_rtde did by itself: "auto-reconnect", "auto-resend", "upload", "stop running program"."""
        return [c for c in self.calls if c[0] == "library" and c[1] == name]

    def drop_link(self) -> None:
        """A network drop: every socket (control, receive, dashboard) breaks."""
        self.link = self.recv_link = False
        self.epoch += 1

    def protective_stop(self) -> None:
        self.safety_mode = 3
        self.program_running = False
        self.pending = None

    def unlock(self) -> None:
        self.safety_mode = 1

    def tcp(self) -> list[float]:
        return [float(v) for v in K.matrix_to_pose(K.fk(self.q, tool=self.tcp_offset))]

    def _log(self, iface: str, name: str, *args: Any) -> None:
        self.calls.append((iface, name, args))

    # -- the library's own behaviour
    def _upload(self, why: str) -> None:
        """script_client sendScript: a new program; the installation TCP applies again."""
        if self.pendant_tcp is None:  # the first upload: the TCP set before it is the pendant's
            self.pendant_tcp = list(self.tcp_offset)
        self._log("library", "upload", why)
        self.uploads += 1
        self.pending = None
        self.tcp_offset = list(self.pendant_tcp)
        self.program_running = self.safety_mode == 1 and self.robot_mode == 7

    def _reconnect(self, why: str) -> None:
        # rtde_control_interface.cpp, reconnect(): connect, then (re)upload the script.
        if self.reconnect_failures > 0:
            self.reconnect_failures -= 1
            raise RuntimeError("Could not connect to: robot at 30004, verify the IP")
        self.link = True
        self._upload(why)

    def _move(self, target: list[float], joints: bool) -> Optional[list[float]]:
        """One move accepted by the script: its end joints, or None when refused (nothing moves)."""
        idx = self.moves
        self.moves += 1
        if idx in self.drop_on:
            # rtde_control_interface.cpp, sendCommand: the send fails, the catch reconnects and re-sends.
            self.drop_link()
            self._log("library", "auto-reconnect", idx)
            self._reconnect("sendCommand reconnect")
            self._log("library", "auto-resend", idx)
        if idx in self.refuse_on or self.teach:
            return None
        if not joints:
            q = K.ik_nearest(K.pose_to_matrix(target), self.q, tool=self.tcp_offset)
            if q is None:
                return None
            target = list(q)
        if idx in self.short_on:
            target = list(np.array(target) - 0.01)
        return [float(v) for v in target] + [idx]

    def _finish(self, item: list) -> bool:
        """Run one accepted move to its end (with its injected fault); False if it did not end there."""
        *target, idx = item
        if idx in self.protective_stop_on:
            self.q = list(0.5 * (np.array(self.q) + np.array(target)))
            self.protective_stop()
            return False
        if idx in self.drop_during:
            self.q = list(0.5 * (np.array(self.q) + np.array(target)))
            self.drop_link()
            # rtde_control_interface.cpp, receiveCallback: reconnects by itself (re-uploading the script).
            self._log("library", "auto-reconnect", idx)
            try:
                self._reconnect("receiveCallback reconnect")
            except RuntimeError:
                pass
            return False
        self.q = list(target)
        return True

    def _progress(self) -> int:
        """getAsyncOperationProgress: one poll runs the pending move to its end (or its fault)."""
        p = self.pending
        if p is None:
            return -1
        if p["lag"] > 0:
            p["lag"] -= 1
            return -1
        if any(item[-1] in self.stall_on for item in p["items"]):
            return 0
        for item in p["items"]:
            if not self._finish(item):
                self.pending = None
                p["done"] = False
                # A stop kills the script: the register keeps its last value ("running").
                return -1 if self.link and self.program_running else 0
        self.pending = None
        p["done"] = True
        return -1


class RTDEControlInterface:
    def __init__(self, ctl: FakeController, hostname: str, frequency: float = -1.0, flags: int = 1, ur_cap_port: int = 50002, rt_priority: int = 0):
        self._ctl = ctl
        ctl._log("control", "__init__", hostname, frequency)
        if not ctl.reachable:
            raise RuntimeError(f"Error: Could not connect to: {hostname} at 30004, verify the IP")
        ver = tuple(int(v) for v in ctl.polyscope.split(".")[:2])
        if ver[0] == 5 and ver[1] > 5 and not ctl.remote:
            raise RuntimeError("ur_rtde: Please enable remote control on the robot!")
        if ctl.user_program or ctl.program_running:
            ctl._log("library", "stop running program")  # stopScript(); db_client_->stop()
            ctl.user_program = False
        ctl.link = True
        ctl._upload("constructor")

    def _command(self, name: str, fn: Any) -> Any:
        """rtde_control_interface.cpp, sendCommand."""
        c = self._ctl
        if not c.link:
            c._log("library", "auto-reconnect", name)
            c._reconnect("sendCommand reconnect")  # raises when it fails; the link stays down
            c._log("library", "auto-resend", name)
        if not c.program_running or c.safety_mode in (3, 6, 7):
            return False
        return fn()

    def _accept(self, items: list, asynchronous: bool) -> bool:
        c = self._ctl
        if any(i is None for i in items):
            return False
        c.pending = p = {"items": items, "done": False, "lag": c.progress_lag if asynchronous else 0}
        if asynchronous:
            return True
        return c._progress() < 0 and p["done"]

    def moveJ(self, q_or_path: Any, speed: float = 1.05, acceleration: float = 1.4, asynchronous: bool = False) -> bool:  # noqa: N802
        c = self._ctl
        if isinstance(q_or_path[0], (list, tuple)):
            asynchronous = bool(speed) if not isinstance(speed, float) else False  # moveJ(path, asynchronous)
            c._log("control", "moveJ", [list(p) for p in q_or_path], asynchronous)
            for p in q_or_path:  # Path::toScriptCode checks each entry first
                _within(p[6], 0, UR_JOINT_VELOCITY_MAX)
                _within(p[7], 0, UR_JOINT_ACCELERATION_MAX)
                _within(p[8], 0, UR_BLEND_MAX)
            # moveJ(path): stopScript, inject the path, sendScript, then wait for the program with no timeout.
            c.program_running = False
            c._upload("moveJ(path)")
            if c.script_start is not None:
                c.script_start.wait()
            return self._command("moveJ(path)", lambda: self._accept([c._move(list(p[:6]), True) for p in q_or_path], asynchronous))
        c._log("control", "moveJ", list(q_or_path), speed, acceleration, asynchronous)
        _within(speed, 0, UR_JOINT_VELOCITY_MAX)
        _within(acceleration, 0, UR_JOINT_ACCELERATION_MAX)
        return self._command("moveJ", lambda: self._accept([c._move(list(q_or_path), True)], asynchronous))

    def moveL(self, pose: Any, speed: float = 0.25, acceleration: float = 1.2, asynchronous: bool = False) -> bool:  # noqa: N802
        c = self._ctl
        c._log("control", "moveL", list(pose), speed, acceleration, asynchronous)
        _within(speed, 0, UR_TOOL_VELOCITY_MAX)
        _within(acceleration, 0, UR_TOOL_ACCELERATION_MAX)
        return self._command("moveL", lambda: self._accept([c._move(list(pose), False)], asynchronous))

    def getAsyncOperationProgress(self) -> int:  # noqa: N802
        # Reads the cached output register: no command, no reconnect.
        return self._ctl._progress()

    def stopJ(self, a: float = 2.0, asynchronous: bool = False) -> None:  # noqa: N802
        c = self._ctl
        c._log("control", "stopJ", a, asynchronous)

        def stop() -> bool:
            c.pending = None  # rtde_control.script, stop_async_move: kills the move thread where the arm is
            return True

        self._command("stopJ", stop)

    def teachMode(self) -> bool:  # noqa: N802
        c = self._ctl
        c._log("control", "teachMode")
        return self._command("teachMode", lambda: setattr(c, "teach", True) or True)

    def endTeachMode(self) -> bool:  # noqa: N802
        c = self._ctl
        c._log("control", "endTeachMode")
        return self._command("endTeachMode", lambda: setattr(c, "teach", False) or True)

    def setTcp(self, tcp_offset: list[float]) -> bool:  # noqa: N802
        c = self._ctl
        c._log("control", "setTcp", list(tcp_offset))
        return self._command("setTcp", lambda: setattr(c, "tcp_offset", list(tcp_offset)) or True)

    def getTCPOffset(self) -> list[float]:  # noqa: N802
        c = self._ctl
        c._log("control", "getTCPOffset")
        out = self._command("getTCPOffset", lambda: list(c.tcp_offset))
        if out is False:
            raise RuntimeError("getTCPOffset() function did not succeed!")
        return out

    def isProgramRunning(self) -> bool:  # noqa: N802
        return self._ctl.program_running  # the cached runtime_state

    def isConnected(self) -> bool:  # noqa: N802
        return self._ctl.link

    def reconnect(self) -> bool:
        c = self._ctl
        c._log("control", "reconnect")
        c._reconnect("reconnect()")
        return True

    def reuploadScript(self) -> bool:  # noqa: N802
        # rtde_control_interface.cpp, reuploadScript: stop a running script, sendScript; does not wait.
        c = self._ctl
        c._log("control", "reuploadScript")
        c._upload("reuploadScript")
        return True

    def stopScript(self) -> None:  # noqa: N802
        c = self._ctl
        c._log("control", "stopScript")
        self._command("stopScript", lambda: setattr(c, "program_running", False))

    def disconnect(self) -> None:
        self._ctl._log("control", "disconnect")


class RTDEReceiveInterface:
    def __init__(self, ctl: FakeController, hostname: str, frequency: float = -1.0, variables: Any = (), verbose: bool = False, use_upper_range_registers: bool = False, rt_priority: int = 0):
        self._ctl = ctl
        ctl._log("receive", "__init__", hostname, frequency)
        if not ctl.reachable:
            raise RuntimeError(f"Error: Could not connect to: {hostname} at 30004, verify the IP")
        ctl.recv_link = True

    # Like ur_rtde's receive thread, reads return the last values even after a drop.
    def getActualQ(self) -> list[float]:  # noqa: N802
        return list(self._ctl.q)

    def getActualTCPPose(self) -> list[float]:  # noqa: N802
        return self._ctl.tcp()

    def isProtectiveStopped(self) -> bool:  # noqa: N802
        return self._ctl.safety_mode == 3

    def isEmergencyStopped(self) -> bool:  # noqa: N802
        return self._ctl.safety_mode in (6, 7)

    def getSafetyMode(self) -> int:  # noqa: N802
        return self._ctl.safety_mode

    def getRobotMode(self) -> int:  # noqa: N802
        return self._ctl.robot_mode

    def getRuntimeState(self) -> int:  # noqa: N802
        # RTDE runtime_state: 1 stopped, 2 playing (ur_rtde's script or a PolyScope program).
        return 2 if self._ctl.program_running or self._ctl.user_program else 1

    def isConnected(self) -> bool:  # noqa: N802
        return self._ctl.recv_link

    def reconnect(self) -> bool:
        c = self._ctl
        c._log("receive", "reconnect")
        if c.reconnect_failures > 0:
            c.reconnect_failures -= 1
            raise RuntimeError("Could not connect to: robot at 30004, verify the IP")
        c.recv_link = True
        return True

    def disconnect(self) -> None:
        self._ctl._log("receive", "disconnect")


class DashboardClient:
    def __init__(self, ctl: FakeController, hostname: str, port: int = 29999, verbose: bool = False):
        self._ctl = ctl
        self._connected = False
        self._epoch = -1

    def connect(self, timeout_ms: int = 2000) -> None:
        c = self._ctl
        c._log("dashboard", "connect")
        # dashboard_client.cpp, connect: on failure it returns (the throw after it is unreachable).
        if c.reachable and c.dashboard_up:
            self._connected = True
            self._epoch = c.epoch

    def _require(self) -> None:
        if not self._connected:
            raise RuntimeError("DashboardClient: Socket has not been instantiated, before calling send function.")
        if self._epoch != self._ctl.epoch or not self._ctl.dashboard_up:
            raise RuntimeError("write: Broken pipe")  # boost::system::system_error

    def isConnected(self) -> bool:  # noqa: N802
        return self._connected  # conn_state_: still CONNECTED after a drop until the next connect()

    def polyscopeVersion(self) -> str:  # noqa: N802
        self._require()
        return self._ctl.polyscope

    def isInRemoteControl(self) -> bool:  # noqa: N802
        self._ctl._log("dashboard", "isInRemoteControl")
        self._require()
        ver = tuple(int(v) for v in self._ctl.polyscope.split(".")[:2])
        if not (ver[0] == 5 and ver[1] > 5):
            print("Warning! isInRemoteControl() function is not supported on the dashboard server for PolyScope "
                  "versions less than 5.6.0", file=sys.stderr)
            return False
        return self._ctl.remote

    def programState(self) -> str:  # noqa: N802
        # dashboard_client.cpp programState: the server's reply as it came, "<STATE> <loaded program>".
        c = self._ctl
        c._log("dashboard", "programState")
        self._require()
        return f"{'PLAYING' if c.user_program or c.program_running else 'STOPPED'} {c.loaded_program}"

    def disconnect(self) -> None:
        self._connected = False
