"""Simulated accelerometer nodes: canopen LocalNodes built from the device EDS.

A :class:`SimulatedNode` behaves on the wire like the real device: it boots (boot-up message,
PRE-OPERATIONAL, heartbeat), obeys NMT, answers SDO from its object dictionary, and while
OPERATIONAL answers every SYNC with TPDO1 carrying the next value of a supplied stream. Writes
are checked against the EDS limits; a "save" to 0x1010 sub 1 persists the parameters to a file
that a rebooted or restarted node reloads, and values never saved are lost on reboot, as on
the real device. Fault knobs make it go silent, reboot, answer late or send malformed frames.

:class:`SimulatedRig` puts nine of them (node IDs configurable) on one python-can bus.
"""

from __future__ import annotations

import heapq
import itertools
import json
import logging
import math
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError

from drivers import device_profile as P
from drivers.atomic import atomic_write_text
from drivers.errors import DriverConfigError, SourceStateError, StoreFileError
from drivers.lifecycle import Lifecycle

__all__ = ["Malformation", "SentAnswer", "SimulatedNode", "SimulatedRig"]

logger = logging.getLogger(__name__)

#: Raw outputs of one node: ``stream(k)`` for the k-th answered SYNC, or an iterable.
RawStream = Callable[[int], float] | Iterable[float]
#: How a malformed TPDO is broken.
Malformation = Literal["short", "long", "nan", "inf", "fault"]
_MALFORMATIONS = ("short", "long", "nan", "inf", "fault")

# Objects whose values survive a "save" (the writable parameters).
_STORED = (P.IDX_SCALE_FACTOR, P.IDX_BIAS, P.IDX_HEARTBEAT_TIME)
_SUB_ALL = 1
_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")
_TPDO_VALID_BIT = 1 << 31
#: canopen's local node (its methods carry no annotations).
_LocalNode: Any = canopen.LocalNode


@dataclass(frozen=True, slots=True)
class SentAnswer:
    """One TPDO1 a node put on the bus (or scheduled, when answering late).

    Attributes
    ----------
    k : int
        Index of the answered SYNC in the node's stream.
    counter : int
        SYNC counter byte echoed (0 when the SYNC carried none).
    data : bytes
        The payload exactly as sent.
    kind : str
        "normal", "late" or the malformation.
    """

    k: int
    counter: int
    data: bytes
    kind: str


class _DelayedSender:
    """One thread sending frames at given times (the "answer late" knob)."""

    def __init__(self, send: Callable[[int, bytes], None]) -> None:
        self._send = send
        self._heap: list[tuple[float, int, int, bytes]] = []
        self._order = itertools.count()
        self._cond = threading.Condition()
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name="simulated-node-late", daemon=True)
        self._thread.start()

    def put(self, due: float, cob_id: int, data: bytes) -> None:
        with self._cond:
            heapq.heappush(self._heap, (due, next(self._order), cob_id, data))
            self._cond.notify()

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify()
        self._thread.join(5.0)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._stopped and (not self._heap or self._heap[0][0] > time.monotonic()):
                    timeout = self._heap[0][0] - time.monotonic() if self._heap else None
                    self._cond.wait(timeout)
                if self._stopped:
                    return
                _, _, cob_id, data = heapq.heappop(self._heap)
            self._send(cob_id, data)


class SimulatedNode:
    """One simulated accelerometer on a canopen network.

    Parameters
    ----------
    node_id : int
        CANopen node ID (1..127).
    network : canopen.Network
        A connected network (its notifier delivers SYNC, NMT and SDO requests).
    stream : callable or iterable
        Raw output for the k-th answered SYNC: ``stream(k)`` or the k-th item. When an
        iterable runs out the node stops answering SYNC (its heartbeat goes on).
    store_path : path, optional
        Non-volatile memory: "save" writes it, boot reads it. Without it "save" is refused
        (abort 0x08000020, data cannot be stored).
    serial_number : int, optional
        Identity 0x1018 sub 4; 0xACC00000 + node_id when omitted.
    status : callable, optional
        ``status(k)`` gives the status byte of answer k (0 when omitted).
    history : int
        How many answers :attr:`sent` remembers.
    eds : path, optional
        Another EDS (the package's by default).
    """

    def __init__(
        self,
        node_id: int,
        network: Any,
        stream: RawStream,
        *,
        store_path: str | Path | None = None,
        serial_number: int | None = None,
        status: Callable[[int], int] | None = None,
        history: int = 100_000,
        eds: str | Path | None = None,
    ) -> None:
        P.check_node_ids([node_id], "node_id")
        if history < 0:
            raise DriverConfigError(f"history: value {history!r} must be >= 0")
        self.node_id = node_id
        self._network = network
        self._eds = eds
        self._values: Callable[[int], float | None]
        if callable(stream):
            fn = stream
            self._values = lambda k: fn(k)
        else:
            it: Iterator[float] = iter(stream)
            self._values = lambda k: next(it, None)
        self._status = status
        self._store_path = Path(store_path) if store_path is not None else None
        self._serial = 0xACC00000 + node_id if serial_number is None else serial_number
        if not 0 <= self._serial <= 0xFFFFFFFF:
            raise DriverConfigError(f"serial_number: value {serial_number!r} outside 0..2**32-1")
        self._lock = threading.RLock()
        self._k = 0
        self._last_value = 0.0
        self._last_status = 0
        self._last_counter = 0
        self._sent: deque[SentAnswer] = deque(maxlen=history)
        self._silent = False
        self._delay_s = 0.0
        self._malformed: Malformation | None = None
        self._malformed_left = 0
        self._refusals: dict[tuple[int, int], int] = {}
        self._delayed: _DelayedSender | None = None
        self._boots = 0
        self._stores = 0
        self._malformed_nmt = 0
        self._attached = False
        self._closed = False
        self._local: Any = _LocalNode(node_id, P.object_dictionary(node_id, eds))
        self._local.add_read_callback(self._on_read)
        self._local.add_write_callback(self._on_write)
        self._load_persistent()

    # ---------------------------------------------------------------- life cycle
    def start(self) -> SimulatedNode:
        """Attach to the network and boot (boot-up message, PRE-OPERATIONAL, heartbeat)."""
        with self._lock:
            if self._closed:
                raise SourceStateError(f"simulated node {self.node_id} is closed")
            if not self._attached:
                self._attach()
            self._boot()
        return self

    def close(self) -> None:
        """Stop the heartbeat and any late sender, leave the network. Safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._detach()
            delayed, self._delayed = self._delayed, None
        if delayed is not None:
            delayed.stop()

    # ---------------------------------------------------------------- fault knobs
    def silence(self) -> None:
        """Go dead: no TPDO, no heartbeat, no SDO or NMT answers (a node with its cable cut)."""
        with self._lock:
            self._silent = True
            self._detach()

    def resume(self) -> None:
        """Undo :meth:`silence` without rebooting (the cable is back, state unchanged)."""
        with self._lock:
            self._silent = False
            if not self._attached and not self._closed:
                self._attach()
                self._local.nmt.start_heartbeat(self._heartbeat_ms())

    def stop_heartbeat(self) -> None:
        """Stop only the heartbeat; TPDO and SDO go on (the next boot restarts it)."""
        with self._lock:
            self._local.nmt.stop_heartbeat()

    def reboot(self) -> None:
        """Power cycle: values not saved are lost, the stored ones reloaded, boot-up sent."""
        with self._lock:
            self._silent = False
            if not self._attached and not self._closed:
                self._attach()
            self._boot()

    def answer_late(self, delay_s: float) -> None:
        """Delay every TPDO by ``delay_s`` seconds (0 restores prompt answers)."""
        if not 0.0 <= delay_s <= 10.0:
            raise DriverConfigError(f"delay_s: value {delay_s!r} outside [0, 10] s")
        with self._lock:
            self._delay_s = delay_s
            if delay_s > 0 and self._delayed is None and not self._closed:
                self._delayed = _DelayedSender(self._send)

    def send_malformed(self, kind: Malformation | None, count: int | None = None) -> None:
        """Replace the next ``count`` TPDOs (all while set, if None) by malformed ones.

        Kinds: "short" (DLC 4), "long" (DLC 8), "nan" and "inf" (non-finite raw value),
        "fault" (status byte with the fault bit set). None restores normal frames.
        """
        if kind is not None and kind not in _MALFORMATIONS:
            raise DriverConfigError(f"kind: {kind!r} is not one of {', '.join(_MALFORMATIONS)}")
        if count is not None and count < 0:
            raise DriverConfigError(f"count: value {count!r} must be >= 0")
        with self._lock:
            self._malformed = kind
            self._malformed_left = -1 if count is None else count

    def refuse(self, index: int, subindex: int, abort_code: int | None) -> None:
        """Abort every SDO write to ``index:subindex`` with ``abort_code`` (None: accept again)."""
        with self._lock:
            if abort_code is None:
                self._refusals.pop((index, subindex), None)
            else:
                self._refusals[(index, subindex)] = abort_code

    # ---------------------------------------------------------------- observation
    @property
    def sent(self) -> tuple[SentAnswer, ...]:
        """TPDOs sent so far (bounded by ``history``), oldest first."""
        with self._lock:
            return tuple(self._sent)

    @property
    def boots(self) -> int:
        """Number of boots (start and reboots)."""
        return self._boots

    @property
    def stores(self) -> int:
        """Number of successful "save" requests."""
        return self._stores

    @property
    def malformed_nmt(self) -> int:
        """NMT frames of a length other than 2 bytes, ignored."""
        return self._malformed_nmt

    @property
    def nmt_state(self) -> str:
        """The node's NMT state ("OPERATIONAL", "PRE-OPERATIONAL", ...)."""
        state: str = self._local.nmt.state
        return state

    def value(self, index: int, subindex: int = 0) -> Any:
        """The present value of an object, decoded (what an SDO upload would return)."""
        with self._lock:
            data = self._local.get_data(index, subindex)
            obj = self._local._find_object(index, subindex)
            return obj.decode_raw(data)

    def stored_values(self) -> dict[str, Any]:
        """Content of the non-volatile file ({} when none)."""
        if self._store_path is None or not self._store_path.exists():
            return {}
        return dict(json.loads(self._store_path.read_text(encoding="utf-8"))["objects"])

    # ---------------------------------------------------------------- network plumbing
    def _attach(self) -> None:
        self._network[self.node_id] = self._local
        # canopen's NMT slave unpacks every NMT frame as two bytes and raises on any other
        # length (logged as an error by the network, and the exception stops the delivery to
        # later subscribers): :meth:`_on_nmt` screens the frames and hands it the good ones.
        self._network.unsubscribe(P.NMT_COB_ID, self._local.nmt.on_command)
        self._network.subscribe(P.SYNC_COB_ID, self._on_sync)
        self._network.subscribe(P.NMT_COB_ID, self._on_nmt)
        self._attached = True

    def _detach(self) -> None:
        if not self._attached:
            return
        self._local.nmt.stop_heartbeat()
        self._network.unsubscribe(P.SYNC_COB_ID, self._on_sync)
        self._network.unsubscribe(P.NMT_COB_ID, self._on_nmt)
        # canopen's own detach unsubscribes its NMT slave: give it back its subscription.
        self._network.subscribe(P.NMT_COB_ID, self._local.nmt.on_command)
        if self.node_id in self._network.nodes:
            del self._network[self.node_id]
        self._attached = False

    def _send(self, cob_id: int, data: bytes) -> None:
        try:
            self._network.send_message(cob_id, data)
        except (can.CanError, RuntimeError, ValueError) as error:  # bus closing under us
            logger.debug("node %d: send 0x%03X failed: %s", self.node_id, cob_id, error)

    def _heartbeat_ms(self) -> int:
        raw = self._local.get_data(P.IDX_HEARTBEAT_TIME, 0)
        value: int = struct.unpack("<H", raw)[0]
        return value

    def _boot(self) -> None:
        self._local.nmt.stop_heartbeat()
        self._local.data_store.clear()
        self._load_persistent()
        self._boots += 1
        # INITIALISING sends the boot-up message; PRE-OPERATIONAL starts the heartbeat.
        self._local.nmt.send_command(P.NMT_CMD_RESET_NODE)
        self._local.nmt.send_command(P.NMT_CMD_PRE_OPERATIONAL)

    # ---------------------------------------------------------------- protocol handlers
    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 2:  # CiA 301: command and node ID, nothing else
            with self._lock:
                self._malformed_nmt += 1
            logger.debug("node %d: malformed NMT frame %s ignored", self.node_id, data.hex())
            return
        self._local.nmt.on_command(can_id, data, timestamp)
        command, target = data[0], data[1]
        if target not in (0, self.node_id):
            return
        if command in (P.NMT_CMD_RESET_NODE, P.NMT_CMD_RESET_COMMUNICATION):
            with self._lock:
                if not self._silent:
                    self._boot()

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            if self._silent or self._closed or self._local.nmt.state != "OPERATIONAL":
                return
            if len(data) > 1:
                return  # not a SYNC (CiA 301: DLC 0, or 1 with the counter)
            cob = self._local.get_data(P.IDX_TPDO1_COMM, 1)
            if _U32.unpack(cob)[0] & _TPDO_VALID_BIT:
                return  # TPDO1 switched off
            k = self._k
            value = self._values(k)
            if value is None:
                return
            self._k += 1
            counter = data[0] if data else 0
            status = self._status(k) & 0xFF if self._status is not None else 0
            self._last_value = float(value)
            self._last_status = status
            self._last_counter = counter
            payload, kind = self._payload(float(value), status, counter)
            delay = self._delay_s
            if delay > 0 and kind == "normal":
                kind = "late"
            self._sent.append(SentAnswer(k, counter, payload, kind))
            delayed = self._delayed
        cob_id = P.TPDO1_BASE + self.node_id
        if delay > 0 and delayed is not None:
            delayed.put(time.monotonic() + delay, cob_id, payload)
        else:
            self._send(cob_id, payload)

    def _payload(self, value: float, status: int, counter: int) -> tuple[bytes, str]:
        kind: str = "normal"
        if self._malformed is not None and self._malformed_left != 0:
            kind = self._malformed
            if self._malformed_left > 0:
                self._malformed_left -= 1
        try:
            packed = P.TPDO1.pack(value, status, counter)
        except (OverflowError, struct.error):
            packed = P.TPDO1.pack(math.copysign(math.inf, value), status, counter)
        if kind == "short":
            return packed[:4], kind
        if kind == "long":
            return packed + b"\x00\x00", kind
        if kind == "nan":
            return P.TPDO1.pack(math.nan, status, counter), kind
        if kind == "inf":
            return P.TPDO1.pack(math.inf, status, counter), kind
        if kind == "fault":
            return P.TPDO1.pack(value, status | P.STATUS_FAULT, counter), kind
        return packed, kind

    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        if index == P.IDX_RAW_OUTPUT:
            return self._last_value
        if index == P.IDX_STATUS:
            return self._last_status
        if index == P.IDX_SYNC_ECHO:
            return self._last_counter
        if index in (P.IDX_STORE, P.IDX_RESTORE) and subindex == _SUB_ALL:
            return 1  # bit 0: the device saves (restores) on command
        if index == P.IDX_IDENTITY and subindex == P.SUB_SERIAL_NUMBER:
            return self._serial
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        refusal = self._refusals.get((index, subindex))
        if refusal is not None:
            raise SdoAbortedError(refusal)
        if od.data_type == canopen.objectdictionary.REAL32:
            (value,) = _F32.unpack(bytes(data))
            low, high = P.real_limits(index, self._eds)
            if not math.isfinite(value):
                raise SdoAbortedError(0x06090030)  # value range of parameter exceeded
            if value < low:
                raise SdoAbortedError(0x06090032)  # value of parameter written too low
            if value > high:
                raise SdoAbortedError(0x06090031)  # value of parameter written too high
        elif index == P.IDX_STORE:
            if subindex != _SUB_ALL:
                raise SdoAbortedError(0x06090011)  # sub-index does not exist
            if _U32.unpack(bytes(data))[0] != P.SAVE_SIGNATURE:
                raise SdoAbortedError(0x08000020)  # data cannot be transferred or stored
            self._save()
        elif index == P.IDX_RESTORE:
            if _U32.unpack(bytes(data))[0] != P.LOAD_SIGNATURE:
                raise SdoAbortedError(0x08000020)
            self._forget()
        elif index == P.IDX_TPDO1_COMM and subindex == 1:
            cob = _U32.unpack(bytes(data))[0]
            if cob & 0x7FF != P.TPDO1_BASE + self.node_id:
                raise SdoAbortedError(0x06090030)  # only the valid bit may change

    # ---------------------------------------------------------------- non-volatile memory
    def _save(self) -> None:
        if self._store_path is None:
            raise SdoAbortedError(0x08000020)
        objects = {}
        for index in _STORED:
            data = self._local.get_data(index, 0)
            objects[f"{index:04X}:00"] = bytes(data).hex()
        document = {"node_id": self.node_id, "objects": objects}
        try:
            atomic_write_text(self._store_path, json.dumps(document, indent=1) + "\n")
        except StoreFileError as error:
            logger.warning("node %d: save failed: %s", self.node_id, error)
            raise SdoAbortedError(0x08000020) from error
        self._stores += 1

    def _forget(self) -> None:
        if self._store_path is not None:
            self._store_path.unlink(missing_ok=True)

    def _load_persistent(self) -> None:
        if self._store_path is None or not self._store_path.exists():
            return
        try:
            document = json.loads(self._store_path.read_text(encoding="utf-8"))
            for key, hex_data in document["objects"].items():
                index_text, sub_text = key.split(":")
                index, subindex = int(index_text, 16), int(sub_text, 16)
                self._local.data_store.setdefault(index, {})[subindex] = bytes.fromhex(hex_data)
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise StoreFileError(f"{self._store_path}: unreadable node memory: {error}") from error


class _ChannelStream:
    """``stream(k)`` of one channel from a rig-wide ``streams(channel, k)``."""

    def __init__(self, fn: Callable[[int, int], float], channel: int) -> None:
        self._fn = fn
        self._channel = channel

    def __call__(self, k: int) -> float:
        return self._fn(self._channel, k)


class SimulatedRig(Lifecycle):
    """Several simulated nodes (nine by default) sharing one bus and one canopen network.

    Parameters
    ----------
    bus : can.BusABC
        Any python-can bus (virtual in tests).
    streams : sequence of streams, or callable
        One stream per node (see :class:`SimulatedNode`), or ``streams(channel, k)`` giving the
        raw output of channel ``channel`` (0-based) for its k-th answered SYNC.
    node_ids : sequence of int
        Node IDs, channel 0 first (1..9 by default).
    store_dir : path, optional
        Directory of the nodes' non-volatile files (``node-<id>.json``).
    own_bus : bool
        Shut the bus down on :meth:`close`.
    **node_options
        Passed to every :class:`SimulatedNode` (``status``, ``history``, ...).
    """

    def __init__(
        self,
        bus: can.BusABC,
        streams: Sequence[RawStream] | Callable[[int, int], float],
        *,
        node_ids: Sequence[int] = P.DEFAULT_NODE_IDS,
        store_dir: str | Path | None = None,
        own_bus: bool = False,
        **node_options: Any,
    ) -> None:
        ids = P.check_node_ids(list(node_ids))
        if callable(streams):
            fn = streams
            per_node: list[RawStream] = [_ChannelStream(fn, c) for c in range(len(ids))]
        else:
            per_node = list(streams)
            if len(per_node) != len(ids):
                raise DriverConfigError(
                    f"streams: expected {len(ids)} (one per node), got {len(per_node)}"
                )
        self._bus = bus
        self._own_bus = own_bus
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.05
        directory = Path(store_dir) if store_dir is not None else None
        self.nodes: tuple[SimulatedNode, ...] = tuple(
            SimulatedNode(
                node_id,
                self.network,
                stream,
                store_path=directory / f"node-{node_id}.json" if directory else None,
                **node_options,
            )
            for node_id, stream in zip(ids, per_node, strict=True)
        )
        self._started = False
        self._closed = False

    @classmethod
    def on_virtual_bus(
        cls, channel: str, streams: Sequence[RawStream] | Callable[[int, int], float], **kwargs: Any
    ) -> SimulatedRig:
        """A rig on its own connection to virtual channel ``channel`` (shut down on close)."""
        bus = can.Bus(
            interface="virtual", channel=channel, receive_own_messages=False, ignore_config=True
        )
        try:
            return cls(bus, streams, own_bus=True, **kwargs)
        except BaseException:
            bus.shutdown()
            raise

    def start(self) -> SimulatedRig:
        """Connect and boot every node."""
        if self._closed:
            raise SourceStateError("simulated rig is closed")
        if not self._started:
            self.network.connect()
            self._started = True
            for node in self.nodes:
                node.start()
        return self

    def close(self) -> None:
        """Stop every node and the network; shut the bus down if owned. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        for node in self.nodes:
            node.close()
        if self.network.notifier is not None:
            self.network.notifier.stop(2.0)
        if self._own_bus:
            self._bus.shutdown()

    def __getitem__(self, channel: int) -> SimulatedNode:
        return self.nodes[channel]

    def __len__(self) -> int:
        return len(self.nodes)
