"""The scale-factor store of the CANopen nodes: calibration read and written over SDO.

Every request has a bounded timeout and a bounded number of attempts. A write is reported
done only after three steps succeed in order: the download, a read-back that is bit-equal to
the float32 written, and the store request (0x1010 sub 1, signature "save"). A failure at any
step raises, and the message says how far it got (for instance "written and verified but NOT
stored": the value then lives in the node's RAM until its next reboot). An abort raises
:class:`drivers.errors.SdoAbortError` with the abort code and its meaning; aborts are final
and never retried, timeouts are.

Never call these methods from the thread that delivers the network's CAN frames (the
notifier): the answer would wait behind the question.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import struct
import threading
from collections.abc import Callable, Sequence
from typing import Any, SupportsFloat, TypeVar

import can
from canopen.sdo.client import SdoClient as _SdoClient
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from drivers import device_profile as P
from drivers.calibration import Calibration
from drivers.errors import (
    DeviceTimeoutError,
    DriverConfigError,
    SdoAbortError,
    VerificationError,
)

__all__ = ["SdoScaleStore", "abort_meaning"]

logger = logging.getLogger(__name__)

_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")
T = TypeVar("T")
#: canopen's SDO client (its constructor carries no annotations).
SdoClient: Any = _SdoClient


def abort_meaning(code: int) -> str:
    """The CiA 301 text of an SDO abort code ("unknown abort code" if not in the table)."""
    text: str = SdoAbortedError.CODES.get(code, "unknown abort code")
    return text


class SdoScaleStore:
    """Scale factor (0x2100) and bias (0x2101) of each node, channel 0 first.

    Parameters
    ----------
    network : canopen.Network
        A connected network; the store subscribes to the nodes' SDO answers on it.
    node_ids : sequence of int
        Node ID of each channel.
    timeout_s : float
        Wait for one SDO answer.
    attempts : int
        Tries per request on timeouts or garbled answers (aborts are never retried).
    eds : path, optional
        The EDS giving limits and types (the package's by default).
    """

    def __init__(
        self,
        network: Any,
        node_ids: Sequence[int] = P.DEFAULT_NODE_IDS,
        *,
        timeout_s: float = 0.2,
        attempts: int = 3,
        eds: str | None = None,
    ) -> None:
        self._ids = P.check_node_ids(list(node_ids))
        if not 0.001 <= timeout_s <= 10.0:
            raise DriverConfigError(f"timeout_s: value {timeout_s!r} outside [0.001, 10] s")
        if isinstance(attempts, bool) or not isinstance(attempts, int) or not 1 <= attempts <= 10:
            raise DriverConfigError(f"attempts: value {attempts!r} outside 1..10")
        self._network = network
        self._attempts = attempts
        self._eds = eds
        self._clients: dict[int, Any] = {}
        self._callbacks: dict[int, Callable[[int, bytearray, float], None]] = {}
        self._locks: dict[int, threading.Lock] = {}
        for node_id in self._ids:
            client = SdoClient(
                P.SDO_RX_BASE + node_id, P.SDO_TX_BASE + node_id, P.client_object_dictionary(eds)
            )
            client.RESPONSE_TIMEOUT = timeout_s
            client.MAX_RETRIES = 1  # retries are ours, so that they stay bounded and counted
            client.network = network
            self._callbacks[node_id] = functools.partial(_bounded_response, client)
            network.subscribe(client.tx_cobid, self._callbacks[node_id])
            self._clients[node_id] = client
            self._locks[node_id] = threading.Lock()
        self._closed = False

    @property
    def n_channels(self) -> int:
        """Number of channels (nodes)."""
        return len(self._ids)

    @property
    def node_ids(self) -> tuple[int, ...]:
        """Node ID of each channel."""
        return self._ids

    def close(self) -> None:
        """Stop listening for SDO answers. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        for node_id, client in self._clients.items():
            with contextlib.suppress(KeyError, ValueError):
                self._network.unsubscribe(client.tx_cobid, self._callbacks[node_id])

    # ---------------------------------------------------------------- calibration
    def read(self, channel: int) -> Calibration:
        """Scale factor and bias of one channel, as the node holds them now."""
        node_id = self._node(channel)
        with self._locks[node_id]:
            return self._read_calibration(node_id)

    def read_all(self) -> tuple[Calibration, ...]:
        """Every channel's calibration, shape (n_channels,)."""
        return tuple(self.read(channel) for channel in range(self.n_channels))

    def write(
        self, channel: int, *, scale: SupportsFloat | None = None, bias: SupportsFloat | None = None
    ) -> Calibration:
        """Download, verify by read-back, store; return the calibration now in the node.

        ``scale`` and ``bias`` may be any real number (``int``, ``float``, ``numpy.float32``,
        ``numpy.int64``, ``fractions.Fraction``, ...); ``bool`` is refused.

        Raises
        ------
        DriverConfigError
            A value outside the EDS limits, or not finite (nothing is sent).
        SdoAbortError
            The node refused a step; the message says which and what was already done.
        DeviceTimeoutError
            No answer after the bounded attempts.
        VerificationError
            The value read back differs from the one written (not stored).
        """
        node_id = self._node(channel)
        if scale is None and bias is None:
            raise DriverConfigError("write: give scale, bias or both")
        writes: list[tuple[str, int, float]] = []
        if scale is not None:
            writes.append(
                (
                    "scale",
                    P.IDX_SCALE_FACTOR,
                    P.check_real("scale", scale, P.IDX_SCALE_FACTOR, self._eds),
                )
            )
        if bias is not None:
            writes.append(("bias", P.IDX_BIAS, P.check_real("bias", bias, P.IDX_BIAS, self._eds)))
        with self._locks[node_id]:
            done: list[str] = []
            for name, index, value in writes:
                wire = _F32.pack(value)
                self._download(node_id, index, 0, wire, f"write {name}", "; ".join(done))
                back = self._upload(node_id, index, 0, f"read-back {name}", "; ".join(done))
                if bytes(back[:4]) != wire or len(back) < 4:
                    raise VerificationError(
                        f"node {node_id}: wrote {name} {value!r} to 0x{index:04X}, read back "
                        f"{_as_float(back)!r}; NOT stored"
                    )
                done.append(f"{name} {value!r} written and verified")
            self._download(
                node_id,
                P.IDX_STORE,
                1,
                _U32.pack(P.SAVE_SIGNATURE),
                "store",
                "; ".join(done) + " but NOT stored",
            )
            result = self._read_calibration(node_id)
        logger.info("node %d: calibration now %s (stored)", node_id, result)
        return result

    # ---------------------------------------------------------------- other objects
    def read_serial_number(self, channel: int) -> int:
        """Identity 0x1018 sub 4 of a channel's node."""
        node_id = self._node(channel)
        with self._locks[node_id]:
            data = self._upload(node_id, P.IDX_IDENTITY, P.SUB_SERIAL_NUMBER, "read serial", "")
        return int(_U32.unpack(bytes(data[:4]).ljust(4, b"\0"))[0])

    def upload(self, channel: int, index: int, subindex: int = 0) -> bytes:
        """Raw bytes of any object (bounded retries, errors as for :meth:`write`)."""
        node_id = self._node(channel)
        with self._locks[node_id]:
            return self._upload(node_id, index, subindex, "read", "")

    def download(self, channel: int, index: int, subindex: int, data: bytes) -> None:
        """Write raw bytes to any object (no read-back, no store)."""
        node_id = self._node(channel)
        with self._locks[node_id]:
            self._download(node_id, index, subindex, data, "write", "")

    # ---------------------------------------------------------------- internals
    def _node(self, channel: int) -> int:
        if isinstance(channel, bool) or not isinstance(channel, int):
            raise DriverConfigError(f"channel: expected an integer, got {channel!r}")
        if not 0 <= channel < len(self._ids):
            raise DriverConfigError(f"channel: value {channel!r} outside 0..{len(self._ids) - 1}")
        return self._ids[channel]

    def _read_calibration(self, node_id: int) -> Calibration:
        scale = _as_float(self._upload(node_id, P.IDX_SCALE_FACTOR, 0, "read scale", ""))
        bias = _as_float(self._upload(node_id, P.IDX_BIAS, 0, "read bias", ""))
        if not (math.isfinite(scale) and math.isfinite(bias)):
            raise VerificationError(
                f"node {node_id}: calibration not finite (scale {scale!r}, bias {bias!r})"
            )
        return Calibration(scale, bias)

    def _upload(self, node_id: int, index: int, subindex: int, op: str, detail: str) -> bytes:
        client = self._clients[node_id]

        def call() -> bytes:
            data: bytes = client.upload(index, subindex)
            return bytes(data)

        return self._retry(node_id, index, subindex, op, detail, call)

    def _download(
        self, node_id: int, index: int, subindex: int, data: bytes, op: str, detail: str
    ) -> None:
        client = self._clients[node_id]
        self._retry(
            node_id, index, subindex, op, detail, lambda: client.download(index, subindex, data)
        )

    def _retry(
        self,
        node_id: int,
        index: int,
        subindex: int,
        op: str,
        detail: str,
        call: Callable[[], T],
    ) -> T:
        last: Exception | None = None
        for attempt in range(1, self._attempts + 1):
            try:
                return call()
            except SdoAbortedError as error:
                raise SdoAbortError(
                    node_id, index, subindex, error.code, abort_meaning(error.code), op, detail
                ) from error
            except (SdoCommunicationError, struct.error, can.CanError) as error:
                last = error
                logger.debug(
                    "node %d: SDO %s 0x%04X:%02X attempt %d/%d failed: %s",
                    node_id,
                    op,
                    index,
                    subindex,
                    attempt,
                    self._attempts,
                    error,
                )
        suffix = f"; {detail}" if detail else ""
        raise DeviceTimeoutError(
            f"node {node_id}: SDO {op} of 0x{index:04X}:{subindex:02X}: no valid answer after "
            f"{self._attempts} attempts ({last}){suffix}"
        ) from last


#: Answers kept while nobody asked (a babbling node must not grow memory without bound).
_MAX_QUEUED_RESPONSES = 16


def _bounded_response(client: Any, can_id: int, data: bytearray, timestamp: float) -> None:
    """canopen's ``SdoClient.on_response`` with a bound: never blocks, drops beyond 16."""
    responses = client.responses
    if responses.qsize() < _MAX_QUEUED_RESPONSES:
        responses.put_nowait(bytes(data))


def _as_float(data: bytes) -> float:
    if len(data) < 4:
        return math.nan
    value: float = _F32.unpack(bytes(data[:4]))[0]
    return value
