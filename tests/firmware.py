"""The C reference actuator firmware (firmware/) as the tests see it.

:func:`build` runs the firmware's one build command (``make -C firmware``);
:func:`library` loads the core through the host-only flat interface
(``firmware/ffi``, ``libdyracfw.so``) with ctypes. The vcan tests run the
Linux node :data:`NODE_BINARY` as a process.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "firmware" / "build"
NODE_BINARY = BUILD / "dyrac-actuator"
LIBRARY = BUILD / "libdyracfw.so"

_D = ctypes.c_double
_PD = ctypes.POINTER(ctypes.c_double)
_PU8 = ctypes.POINTER(ctypes.c_uint8)


@lru_cache(maxsize=1)
def build() -> Path:
    """Build the firmware (a no-op when up to date); skip when no C compiler exists here."""
    if shutil.which("make") is None or shutil.which("cc") is None:
        pytest.skip("no C compiler or make here (scripts/test installs them)")
    out = subprocess.run(["make", "-C", str(ROOT / "firmware"), "-s"], capture_output=True, text=True)
    if out.returncode != 0:
        pytest.fail(f"the firmware does not build:\n{out.stdout}{out.stderr}")
    return BUILD


def _bind(lib: ctypes.CDLL) -> ctypes.CDLL:
    sig = {
        "dyrac_ffi_frame_count": (ctypes.c_int, []),
        "dyrac_ffi_encode": (ctypes.c_int, [ctypes.c_uint32, ctypes.c_uint8, _PD, _PU8, ctypes.c_size_t]),
        "dyrac_ffi_decode": (ctypes.c_int, [ctypes.c_uint32, _PU8, ctypes.c_size_t, _PD]),
        "dyrac_ffi_identity": (None, [ctypes.POINTER(ctypes.c_uint32)] * 3),
        "dyrac_ffi_e2e_new": (ctypes.c_void_p, [ctypes.c_uint8, ctypes.c_uint16, ctypes.c_uint8, ctypes.c_uint8]),
        "dyrac_ffi_e2e_check": (ctypes.c_int, [ctypes.c_void_p, _PU8, ctypes.c_size_t]),
        "dyrac_ffi_e2e_reset": (None, [ctypes.c_void_p]),
        "dyrac_ffi_free": (None, [ctypes.c_void_p]),
        "dyrac_ffi_model_new": (ctypes.c_void_p, [_PD, ctypes.c_int, _D, _D, _D]),
        "dyrac_ffi_model_reset": (None, [ctypes.c_void_p, _D, _D, _D]),
        "dyrac_ffi_model_set_wall": (None, [ctypes.c_void_p, ctypes.c_int, _D]),
        "dyrac_ffi_model_run": (None, [ctypes.c_void_p, ctypes.c_int, _PD, _PD, _PD, _PD]),
        "dyrac_ffi_node_new": (ctypes.c_void_p, [_D, ctypes.c_uint8, _D]),
        "dyrac_ffi_node_boot": (None, [ctypes.c_void_p]),
        "dyrac_ffi_node_frame": (None, [ctypes.c_void_p, ctypes.c_uint32, _PU8, ctypes.c_uint8]),
        "dyrac_ffi_node_sync_lost": (None, [ctypes.c_void_p]),
        "dyrac_ffi_node_tick": (None, [ctypes.c_void_p, _D]),
        "dyrac_ffi_node_send_status": (None, [ctypes.c_void_p]),
        "dyrac_ffi_node_state": (ctypes.c_int, [ctypes.c_void_p]),
        "dyrac_ffi_node_faults": (ctypes.c_int, [ctypes.c_void_p]),
        "dyrac_ffi_node_cycle": (ctypes.c_longlong, [ctypes.c_void_p]),
        "dyrac_ffi_node_rejected": (ctypes.c_uint, [ctypes.c_void_p]),
        "dyrac_ffi_node_feed": (None, [ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(ctypes.c_uint32), _PU8, _PU8]),
        "dyrac_ffi_node_take": (ctypes.c_int, [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint32), _PU8, _PU8,
                                               ctypes.c_int]),
    }
    for name, (res, args) in sig.items():
        fn = getattr(lib, name)
        fn.restype = res
        fn.argtypes = args
    return lib


@lru_cache(maxsize=1)
def library() -> ctypes.CDLL:
    build()
    return _bind(ctypes.CDLL(str(LIBRARY)))


def _bytes(data: bytes) -> ctypes.Array:
    return (ctypes.c_uint8 * max(1, len(data))).from_buffer_copy(bytes(data) or b"\0")


def encode(frame_id: int, counter: int, values: tuple[float, ...]) -> bytes | int:
    """The C codec's frame, or its negative error code."""
    lib = library()
    out = (ctypes.c_uint8 * 64)()
    vals = (ctypes.c_double * max(1, len(values)))(*values)
    n = lib.dyrac_ffi_encode(frame_id, counter, vals, out, 64)
    return bytes(out[:n]) if n >= 0 else n


def decode(frame_id: int, data: bytes) -> tuple[float, ...] | int:
    lib = library()
    vals = (ctypes.c_double * 8)()
    n = lib.dyrac_ffi_decode(frame_id, _bytes(data), len(data), vals)
    return tuple(vals[:n]) if n >= 0 else n


def identity() -> tuple[int, int, int]:
    lib = library()
    a, b, c = ctypes.c_uint32(), ctypes.c_uint32(), ctypes.c_uint32()
    lib.dyrac_ffi_identity(ctypes.byref(a), ctypes.byref(b), ctypes.byref(c))
    return a.value, b.value, c.value


class E2EReceiver:
    """The C E2E receiver, with the Python receiver's ``check``."""

    def __init__(self, length: int, data_id: int, max_delta: int = 2, resync_frames: int = 3) -> None:
        self._lib = library()
        self._p = self._lib.dyrac_ffi_e2e_new(length, data_id, max_delta, resync_frames)
        if not self._p:
            raise ValueError("bad E2E receiver settings")

    def check(self, data: bytes) -> int:
        return self._lib.dyrac_ffi_e2e_check(self._p, _bytes(data), len(data))

    def reset(self) -> None:
        self._lib.dyrac_ffi_e2e_reset(self._p)

    def __del__(self) -> None:
        if getattr(self, "_p", None):
            self._lib.dyrac_ffi_free(self._p)


STATE_COLUMNS = ("x", "v", "motor_position", "motor_velocity", "stiffness", "damping",
                 "spring_torque", "contact")


class ActuatorModel:
    """The C actuator model (firmware/core/dyrac_model.c)."""

    def __init__(self, params, period: float, k0: float, b0: float) -> None:  # sim_ecu ActuatorParams
        self._lib = library()
        p = (ctypes.c_double * 9)(params.inertia, params.joint_cutoff_hz, params.stiffness_cutoff_hz,
                                  params.wall_stiffness, params.wall_damping, params.contact_margin,
                                  params.stiffness_min, params.stiffness_max, params.damping_max)
        self._p = self._lib.dyrac_ffi_model_new(p, params.contact_substeps, period, k0, b0)
        if not self._p:
            raise ValueError("bad model parameters")

    def reset(self, position: float, k: float, b: float) -> None:
        self._lib.dyrac_ffi_model_reset(self._p, position, k, b)

    def set_wall(self, enabled: bool, position: float) -> None:
        self._lib.dyrac_ffi_model_set_wall(self._p, int(enabled), position)

    def run(self, q: np.ndarray, k: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Step once per set point; (n, 8) states after each step, :data:`STATE_COLUMNS`."""
        n = len(q)
        arrs = [np.ascontiguousarray(a, dtype=np.float64) for a in (q, k, b)]
        out = np.empty((n, len(STATE_COLUMNS)))
        ptr = [a.ctypes.data_as(_PD) for a in arrs]
        self._lib.dyrac_ffi_model_run(self._p, n, *ptr, out.ctypes.data_as(_PD))
        return out

    def __del__(self) -> None:
        if getattr(self, "_p", None):
            self._lib.dyrac_ffi_free(self._p)


class ActuatorNode:
    """The C actuator node: feed it frames, take the frames it sent."""

    def __init__(self, watchdog_timeout: float = 0.010, max_delta: int = 2, sync_timeout: float = 0.010) -> None:
        self._lib = library()
        self._p = self._lib.dyrac_ffi_node_new(watchdog_timeout, max_delta, sync_timeout)
        if not self._p:
            raise ValueError("bad node configuration")

    def boot(self) -> list[tuple[int, bytes]]:
        self._lib.dyrac_ffi_node_boot(self._p)
        return self.take()

    def frame(self, frame_id: int, data: bytes) -> list[tuple[int, bytes]]:
        self._lib.dyrac_ffi_node_frame(self._p, frame_id, _bytes(data), len(data))
        return self.take()

    def tick(self, now: float) -> list[tuple[int, bytes]]:
        """Its own clock reads ``now`` (s): SYNC supervision, the idle heartbeat."""
        self._lib.dyrac_ffi_node_tick(self._p, now)
        return self.take()

    def take(self) -> list[tuple[int, bytes]]:
        ids = (ctypes.c_uint32 * 64)()
        lens = (ctypes.c_uint8 * 64)()
        data = (ctypes.c_uint8 * (64 * 64))()
        n = self._lib.dyrac_ffi_node_take(self._p, ids, lens, data, 64)
        return [(ids[i], bytes(data[64 * i: 64 * i + lens[i]])) for i in range(n)]

    @staticmethod
    def batch(frames: list[tuple[int, bytes]]) -> tuple:
        """Frames as the C buffers :meth:`feed` takes (built once, outside any timing)."""
        n = len(frames)
        ids = (ctypes.c_uint32 * n)(*(f for f, _ in frames))
        lens = (ctypes.c_uint8 * n)(*(len(d) for _, d in frames))
        data = (ctypes.c_uint8 * (64 * n))()
        for i, (_, d) in enumerate(frames):
            ctypes.memmove(ctypes.byref(data, 64 * i), d, len(d))
        return n, ids, lens, data

    def feed(self, batch: tuple) -> None:
        """Feed a :meth:`batch` in one call, dropping what the node sends (benchmarks)."""
        self._lib.dyrac_ffi_node_feed(self._p, *batch)

    @property
    def state(self) -> int:
        return self._lib.dyrac_ffi_node_state(self._p)

    @property
    def faults(self) -> int:
        return self._lib.dyrac_ffi_node_faults(self._p)

    @property
    def rejected_requests(self) -> int:
        return self._lib.dyrac_ffi_node_rejected(self._p)

    def __del__(self) -> None:
        if getattr(self, "_p", None):
            self._lib.dyrac_ffi_free(self._p)


class CTarget:
    """The C actuator node as a conformance target in this process (as conformance.sim.SimTarget
    is for the simulated ones): the tester gets an in-process bus, every frame on it is fed to
    the node, what the node sends goes back on it, and the harness owns the node's own clock
    (``pump``, ``advance``, ``now``, ``power_on``: :class:`dyrac.conformance.Tester`'s harness)."""

    _unique = 0

    def __init__(self, protocol, **node_options) -> None:
        from dyrac.hal.bus import BusConfig, open_bus

        CTarget._unique += 1
        bc = BusConfig(interface="inproc", channel=f"c-conformance-{CTarget._unique}")
        self.protocol = protocol
        self._bc = bc
        self.tester_bus = open_bus(bc)  # first: it hears the boot
        self._bus = open_bus(bc)
        p = protocol
        self._codecs = {c.frame_id: c for c in (p.JOINT_STATE, p.STIFF_STATE, p.ACTUATOR_STATUS, p.ACTUATOR_IDENTITY)}
        self._options = node_options
        self.node: ActuatorNode | None = None
        self.clock = 0.0

    def _send(self, frames: list[tuple[int, bytes]]) -> None:
        from dyrac.hal.endpoint import Frame

        for frame_id, data in frames:
            c = self._codecs[frame_id]
            self._bus.send(Frame(frame_id, data, c.is_fd, c.brs))

    def power_on(self) -> None:
        if self.node is None:
            self.node = ActuatorNode(**self._options)
            self._send(self.node.boot())
            self._send(self.node.tick(self.clock))

    def pump(self) -> None:
        if self.node is None:
            return
        while (msg := self._bus.recv(0.0)) is not None:
            self._send(self.node.frame(msg.arbitration_id, bytes(msg.data)))
        self._send(self.node.tick(self.clock))

    def advance(self, seconds: float) -> None:
        self.clock += seconds
        self.pump()

    def now(self) -> float:
        return self.clock

    def close(self) -> None:
        self.tester_bus.shutdown()
        self._bus.shutdown()
