"""The simulated accelerometer node on the wire: boot, NMT, SYNC answers, SDO, memory, faults."""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import canopen
import pytest

from drivers import device_profile as P
from drivers.errors import DeviceTimeoutError, DriverConfigError, SdoAbortError
from drivers.sdo_store import SdoScaleStore
from drivers.simulated_node import SimulatedNode, SimulatedRig
from tests.helpers import wait_until

Until = Callable[..., bool]


def make_node(client: Any, **kwargs: Any) -> tuple[SimulatedNode, Any]:
    """A node with ID 5 on its own network on the client's channel."""
    network = canopen.Network(
        __import__("can").Bus(
            interface="virtual",
            channel=client.bus.channel_id,
            receive_own_messages=False,
            ignore_config=True,
        )
    )
    network.NOTIFIER_CYCLE = 0.05
    network.connect()
    kwargs.setdefault("stream", lambda k: 0.5 + k)
    node = SimulatedNode(5, network, **kwargs)
    return node, network


def close(node: SimulatedNode, network: Any) -> None:
    node.close()
    network.disconnect()


def sync(client: Any, counter: int | None = None) -> None:
    client.send(P.SYNC_COB_ID, b"" if counter is None else bytes([counter]))


def handled_so_far(client: Any, node_id: int = 5) -> None:
    """Wait until the node has handled every frame sent to it and the client has all its answers.

    The node handles its frames one at a time in arrival order and answers SDO in any NMT
    state, so its answer to an SDO upload sent now follows every frame it sent for the frames
    before; the client records that answer after them. A test that asserts a frame did not
    come waits here instead of sleeping.
    """
    answers = 0x580 + node_id
    before = len(client.of(answers))
    upload = bytes([0x40, P.IDX_DEVICE_TYPE & 0xFF, P.IDX_DEVICE_TYPE >> 8, 0, 0, 0, 0, 0])
    client.send(0x600 + node_id, upload)
    wait_until(lambda: len(client.of(answers)) > before, what=f"node {node_id}'s SDO answer")


#: CAN ID of :func:`recorded_so_far`'s marker (no node of the tests uses it).
MARKER = 0x7FF


def recorded_so_far(client: Any) -> None:
    """Wait until the client has recorded every frame already on the channel.

    A marker sent now from a bus of its own queues behind them (the virtual bus delivers in
    order), so once the client has recorded the marker it has recorded them too.
    """
    before = len(client.of(MARKER))
    with can.Bus(
        interface="virtual",
        channel=client.bus.channel_id,
        receive_own_messages=False,
        ignore_config=True,
    ) as bus:
        bus.send(can.Message(arbitration_id=MARKER, is_extended_id=False))
    wait_until(lambda: len(client.of(MARKER)) > before, what="the client to record a marker")


def test_boot_heartbeat_and_nmt(client: Any, until: Until) -> None:
    node, network = make_node(client)
    try:
        node.start()
        assert until(lambda: client.of(0x705)[:1] == [b"\x00"])  # boot-up first
        assert until(lambda: b"\x7f" in client.of(0x705))  # then PRE-OPERATIONAL heartbeats
        sync(client, 1)
        handled_so_far(client)
        assert client.of(0x185) == []  # no PDO before NMT start
        client.send(0x000, bytes([P.NMT_CMD_START, 5]))
        assert until(lambda: node.nmt_state == "OPERATIONAL")
        assert until(lambda: b"\x05" in client.of(0x705))
        client.send(0x000, bytes([P.NMT_CMD_STOP, 0]))  # broadcast
        assert until(lambda: node.nmt_state == "STOPPED")
        sync(client, 2)
        handled_so_far(client)
        assert client.of(0x185) == []
    finally:
        close(node, network)


def test_sync_answers_carry_stream_value_status_and_echo(client: Any, until: Until) -> None:
    node, network = make_node(client, stream=iter([1.25, -2.5e-3, 7.0]), status=lambda k: 2 * k)
    try:
        node.start()
        client.send(0x000, bytes([P.NMT_CMD_START, 5]))
        assert until(lambda: node.nmt_state == "OPERATIONAL")
        for counter in (7, None, 240, 1):
            sync(client, counter)
            time.sleep(0.01)
        assert until(lambda: len(client.of(0x185)) == 3)
        handled_so_far(client)  # the fourth SYNC too
        frames = client.of(0x185)
        assert frames == [
            struct.pack("<fBB", 1.25, 0, 7),
            struct.pack("<fBB", -2.5e-3, 2, 0),
            struct.pack("<fBB", 7.0, 4, 240),
        ]  # the stream ran out: the fourth SYNC is not answered
        assert [a.kind for a in node.sent] == ["normal"] * 3
        assert node.value(P.IDX_RAW_OUTPUT) == P.float32(7.0)
        assert node.value(P.IDX_SYNC_ECHO) == 240
    finally:
        close(node, network)


def test_tpdo_can_be_switched_off_by_its_cob_id(client: Any, until: Until) -> None:
    node, network = make_node(client)
    store = SdoScaleStore(client.network, [5], timeout_s=0.1)
    try:
        node.start()
        client.send(0x000, bytes([P.NMT_CMD_START, 5]))
        assert until(lambda: node.nmt_state == "OPERATIONAL")
        store.download(0, P.IDX_TPDO1_COMM, 1, struct.pack("<I", 0x80000185))
        sync(client, 1)
        handled_so_far(client)
        assert client.of(0x185) == []
        with pytest.raises(SdoAbortError, match="0x06090030"):
            store.download(0, P.IDX_TPDO1_COMM, 1, struct.pack("<I", 0x190))
        with pytest.raises(SdoAbortError, match=r"0x06010002 \(Attempt to write a read only"):
            store.download(0, P.IDX_TPDO1_MAP, 1, struct.pack("<I", 0))
    finally:
        store.close()
        close(node, network)


def test_identity_and_mapping_from_the_eds(client: Any, until: Until) -> None:
    node, network = make_node(client, serial_number=123456)
    store = SdoScaleStore(client.network, [5], timeout_s=0.1)
    try:
        node.start()
        assert store.read_serial_number(0) == 123456
        assert store.upload(0, P.IDX_IDENTITY, P.SUB_PRODUCT_CODE) == struct.pack("<I", 0xA01)
        mapping = [store.upload(0, P.IDX_TPDO1_MAP, sub) for sub in (1, 2, 3)]
        assert [struct.unpack("<I", m)[0] for m in mapping] == list(P.TPDO1_MAPPING)
        assert store.upload(0, P.IDX_TPDO1_COMM, 1) == struct.pack("<I", 0x185)
        assert store.upload(0, P.IDX_STORE, 1) == struct.pack("<I", 1)
        assert store.upload(0, 0x1008) == b"accelgw-acc1"
    finally:
        store.close()
        close(node, network)


def test_writes_checked_against_eds_limits(client: Any) -> None:
    node, network = make_node(client)
    store = SdoScaleStore(client.network, [5], timeout_s=0.1)
    try:
        node.start()
        cases = [
            (P.IDX_SCALE_FACTOR, 0.0, 0x06090032),
            (P.IDX_SCALE_FACTOR, 1001.0, 0x06090031),
            (P.IDX_SCALE_FACTOR, math.nan, 0x06090030),
            (P.IDX_BIAS, -101.0, 0x06090032),
        ]
        for index, value, code in cases:
            with pytest.raises(SdoAbortError) as caught:
                store.download(0, index, 0, struct.pack("<f", value))
            assert caught.value.code == code
        assert store.read(0).scale == 1.0 and store.read(0).bias == 0.0
        with pytest.raises(SdoAbortError, match="0x06070010"):  # wrong length for REAL32
            store.download(0, P.IDX_SCALE_FACTOR, 0, b"\x00\x00")
        with pytest.raises(SdoAbortError, match="0x06020000"):
            store.upload(0, 0x3000)
    finally:
        store.close()
        close(node, network)


def test_save_persists_across_reboot_and_restart(client: Any, tmp_path: Path, until: Until) -> None:
    path = tmp_path / "node5.json"
    node, network = make_node(client, store_path=path)
    # Generous SDO timeout and waits: a busy machine may stall either side for a while.
    store = SdoScaleStore(client.network, [5], timeout_s=1.0)
    try:
        node.start()
        with pytest.raises(SdoAbortError, match="0x08000020"):  # wrong signature
            store.download(0, P.IDX_STORE, 1, b"safe")
        assert not path.exists()
        assert store.write(0, scale=2.5, bias=0.125).scale == 2.5  # written, verified, saved
        assert node.stores == 1
        store.download(0, P.IDX_SCALE_FACTOR, 0, struct.pack("<f", 9.0))  # RAM only
        assert node.value(P.IDX_SCALE_FACTOR) == 9.0
        node.reboot()
        assert node.value(P.IDX_SCALE_FACTOR) == 2.5  # unsaved value lost, saved one back
        client.send(0x000, bytes([P.NMT_CMD_RESET_NODE, 5]))  # a reset from the master too
        assert until(lambda: node.boots == 3, timeout=30.0)
        assert store.read(0).bias == 0.125
    finally:
        store.close()
        close(node, network)
    again, network = make_node(client, store_path=path)
    store = SdoScaleStore(client.network, [5], timeout_s=1.0)
    try:
        again.start()
        assert store.read(0).scale == 2.5  # a new node from the same memory file
        store.download(0, P.IDX_RESTORE, 1, b"load")  # restore defaults (after reset)
        again.reboot()
        assert store.read(0).scale == 1.0
    finally:
        store.close()
        close(again, network)


def test_save_without_memory_is_refused(client: Any) -> None:
    node, network = make_node(client)
    store = SdoScaleStore(client.network, [5], timeout_s=0.1)
    try:
        node.start()
        with pytest.raises(SdoAbortError, match=r"store .* NOT stored"):
            store.write(0, scale=3.0)
    finally:
        store.close()
        close(node, network)


def test_silence_and_resume(client: Any, until: Until) -> None:
    node, network = make_node(client)
    store = SdoScaleStore(client.network, [5], timeout_s=0.05, attempts=2)
    try:
        node.start()
        client.send(0x000, bytes([P.NMT_CMD_START, 5]))
        assert until(lambda: node.nmt_state == "OPERATIONAL")
        node.silence()
        recorded_so_far(client)  # what the node sent before it went dead
        before = len(client.frames)
        sync(client, 1)
        # A frame that must not come cannot be waited for: let more than two heartbeat periods
        # pass (a busy machine only lengthens them), then look at all that arrived until now.
        time.sleep(0.25)
        recorded_so_far(client)
        assert [cid for _, cid, _ in client.frames[before:] if cid not in (0x80, MARKER)] == []
        with pytest.raises(DeviceTimeoutError, match="no valid answer after 2 attempts"):
            store.read(0)
        node.resume()
        assert until(lambda: b"\x05" in client.of(0x705)[-1:])  # still OPERATIONAL
        sync(client, 2)
        assert until(lambda: len(client.of(0x185)) == 1)
    finally:
        store.close()
        close(node, network)


def test_late_and_malformed_answers(client: Any, until: Until) -> None:
    node, network = make_node(client)
    try:
        node.start()
        client.send(0x000, bytes([P.NMT_CMD_START, 5]))
        assert until(lambda: node.nmt_state == "OPERATIONAL")
        node.answer_late(0.1)
        start = time.monotonic()
        sync(client, 1)
        assert until(lambda: len(client.of(0x185)) == 1)
        arrival = next(t for t, cid, _ in client.frames if cid == 0x185)
        assert arrival - start >= 0.1
        node.answer_late(0.0)
        for kind in ("short", "long", "nan", "inf", "fault"):
            node.send_malformed(kind, count=1)  # type: ignore[arg-type]
            sync(client, 2)
            time.sleep(0.01)
        sync(client, 3)
        assert until(lambda: len(client.of(0x185)) == 7)
        frames = client.of(0x185)[1:]
        assert [len(f) for f in frames] == [4, 8, 6, 6, 6, 6]
        assert math.isnan(struct.unpack("<f", frames[2][:4])[0])
        assert math.isinf(struct.unpack("<f", frames[3][:4])[0])
        assert frames[4][4] & P.STATUS_FAULT
        assert frames[5] == struct.pack("<fBB", P.float32(0.5 + 6), 0, 3)  # normal again
        assert [a.kind for a in node.sent] == [
            "late",
            "short",
            "long",
            "nan",
            "inf",
            "fault",
            "normal",
        ]
        with pytest.raises(DriverConfigError, match="kind: 'odd' is not one of"):
            node.send_malformed("odd")  # type: ignore[arg-type]
        with pytest.raises(DriverConfigError, match="delay_s: value -1"):
            node.answer_late(-1)
    finally:
        close(node, network)


def test_rig_validation(channel: str) -> None:
    with pytest.raises(DriverConfigError, match=r"streams: expected 9 \(one per node\), got 2"):
        SimulatedRig.on_virtual_bus(channel, [iter([]), iter([])])
    with pytest.raises(DriverConfigError, match="duplicate node IDs"):
        SimulatedRig.on_virtual_bus(channel, lambda c, k: 0.0, node_ids=[1, 1])
    with pytest.raises(DriverConfigError, match=r"node ID 128 outside 1\.\.127"):
        SimulatedRig.on_virtual_bus(channel, lambda c, k: 0.0, node_ids=[128])


def test_malformed_nmt_frames_counted_and_ignored_quietly(
    client: Any, until: Until, caplog: pytest.LogCaptureFixture
) -> None:
    node, network = make_node(client)
    try:
        node.start()
        assert until(lambda: node.nmt_state == "PRE-OPERATIONAL", timeout=30.0)
        caplog.set_level(logging.DEBUG)
        for data in [bytes([P.NMT_CMD_START])] * 20 + [b"", bytes([P.NMT_CMD_START, 5, 0])]:
            client.send(0x000, data)
        assert until(lambda: node.malformed_nmt == 22, timeout=30.0)
        client.send(0x000, bytes([P.NMT_CMD_START, 5]))  # a good command still works
        assert until(lambda: node.nmt_state == "OPERATIONAL", timeout=30.0)
    finally:
        close(node, network)
    noisy = [r for r in caplog.records if r.levelno > logging.DEBUG and "unpack" in r.getMessage()]
    assert noisy == []
    quiet = [r for r in caplog.records if "malformed NMT" in r.getMessage()]
    assert len(quiet) == 22 and all(r.levelno == logging.DEBUG for r in quiet)
