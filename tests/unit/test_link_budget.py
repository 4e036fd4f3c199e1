"""The link's per-tick budgets (fcu/mavlink/link.py): input read, queued, handled and dropped; output by priority."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.mavlink.link import (
    PRIO_CRITICAL,
    PRIO_NAV,
    PRIO_OTHER,
    RX_BYTES_PER_TICK,
    RX_MSGS_PER_TICK,
    RX_QUEUE_MAX,
    TX_BURST_BYTES,
    TX_RATE_BYTES_S,
    GcsLink,
    TxBudget,
    max_frame_bytes,
    priority_of,
)

MAV = mavlink


class Wire:
    """Two channels of byte buffers and a clock (µs) the test advances."""

    def __init__(self) -> None:
        self.rx = [bytearray(), bytearray()]
        self.tx = [bytearray(), bytearray()]
        self.t_us = 0

    def read(self, ch: int, n: int) -> bytes:
        data = bytes(self.rx[ch][:n])
        del self.rx[ch][:n]
        return data

    def write(self, ch: int, data: bytes) -> None:
        self.tx[ch] += data


def frames(n: int, sysid: int = 255) -> bytes:
    out = bytearray()

    class Sink:
        def write(self, data: bytes) -> None:
            out.extend(data)

    gcs = MAV.MAVLink(Sink(), srcSystem=sysid, srcComponent=190)
    for i in range(n):
        gcs.param_request_read_send(1, 1, b"", i)
    return bytes(out)


def rig() -> tuple[Wire, GcsLink, list]:
    wire = Wire()
    link = GcsLink(2, wire.read, wire.write, lambda: wire.t_us)
    seen: list = []
    link.register("PARAM_REQUEST_READ", lambda ch, msg: seen.append(msg.param_index))
    return wire, link, seen


def test_priorities_of_messages():
    assert priority_of(MAV.MAVLINK_MSG_ID_HEARTBEAT) == PRIO_CRITICAL
    assert priority_of(MAV.MAVLINK_MSG_ID_COMMAND_ACK) == PRIO_CRITICAL
    assert priority_of(MAV.MAVLINK_MSG_ID_STATUSTEXT) == PRIO_CRITICAL
    assert priority_of(MAV.MAVLINK_MSG_ID_ATTITUDE) == PRIO_NAV
    assert priority_of(MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == PRIO_NAV
    assert priority_of(MAV.MAVLINK_MSG_ID_PARAM_VALUE) == PRIO_OTHER
    assert priority_of(MAV.MAVLINK_MSG_ID_SYS_STATUS) == PRIO_OTHER


def test_a_burst_within_the_budget_is_handled_in_the_tick_it_arrived():
    wire, link, seen = rig()
    wire.rx[0] += frames(RX_MSGS_PER_TICK)
    assert link.service() == RX_MSGS_PER_TICK
    assert seen == list(range(RX_MSGS_PER_TICK)) and not link.channels[0].rx_queue


def test_more_than_the_budget_waits_in_order_and_nothing_is_lost_below_the_queue_bound():
    wire, link, seen = rig()
    n = 40
    wire.rx[0] += frames(n)
    handled = []
    for _ in range(10):
        handled.append(link.service())
    assert max(handled) == RX_MSGS_PER_TICK
    assert seen == list(range(n))  # oldest first, every one
    st = link.channels[0].stats
    assert st.rx_dropped == 0 and st.rx_deferred > 0 and st.rx_queue_peak > RX_MSGS_PER_TICK


def test_the_bytes_read_per_tick_are_bounded_and_the_rest_waits_in_the_hal():
    wire, link, _ = rig()
    wire.rx[0] += frames(200)
    total = len(wire.rx[0])
    link.service()
    assert total - len(wire.rx[0]) == RX_BYTES_PER_TICK
    assert link.channels[0].stats.rx_byte_limited == 1


def test_a_full_queue_drops_and_counts_and_the_other_channel_is_untouched():
    wire, link, _ = rig()
    for _ in range(200):  # a flood far beyond 8 a tick
        wire.rx[0] += frames(60)
        wire.rx[1] += frames(1, sysid=254)
        link.service()
    st0, st1 = link.channels[0].stats, link.channels[1].stats
    assert st0.rx_dropped > 0 and st0.rx_queue_peak <= RX_QUEUE_MAX
    assert st1.rx_dropped == 0 and st1.rx_msgs == 200  # one a tick on channel 1: every one handled at once
    counters = link.load_counters()
    assert counters["rx_dropped"] == [st0.rx_dropped, 0]


def test_output_over_budget_drops_other_first_then_position_and_never_the_heartbeat():
    b = TxBudget()
    assert b.tokens == TX_BURST_BYTES
    b.refill(0)
    b.charge(TX_BURST_BYTES - 1000)  # 1000 bytes left: below "other"'s reserve, above position's
    assert not b.allows(PRIO_OTHER, 40) and b.allows(PRIO_NAV, 40) and b.allows(PRIO_CRITICAL, 40)
    b.charge(600)  # 400 left: only critical
    assert not b.allows(PRIO_NAV, 40) and b.allows(PRIO_CRITICAL, 40)
    b.refill(1_000_000)  # a second later: full again, never above the burst
    assert b.tokens == TX_BURST_BYTES
    assert TX_RATE_BYTES_S * 1.0 >= TX_BURST_BYTES


def test_a_channel_over_budget_drops_by_priority_and_counts_but_sends_heartbeats():
    _, link, _ = rig()
    ch = link.channels[0]
    enc = ch.mav
    param = enc.param_value_encode(b"X", 1.0, MAV.MAV_PARAM_TYPE_REAL32, 1, 0)
    att = enc.attitude_encode(0, 0, 0, 0, 0, 0, 0)
    sent = {"param": 0, "att": 0}
    for _ in range(400):  # one tick's worth of time: far more than 64 KiB/s would carry
        sent["param"] += ch.send(param)
    for _ in range(20):
        sent["att"] += ch.send(att)
    assert ch.stats.tx_dropped[PRIO_OTHER] > 0 and ch.stats.tx_dropped[PRIO_NAV] == 0
    assert sent["param"] * max_frame_bytes(param) <= TX_BURST_BYTES
    for _ in range(200):  # drain even the critical share
        ch.send(enc.command_ack_encode(1, 0))
    assert ch.stats.tx_dropped[PRIO_CRITICAL] > 0
    before = ch.stats.tx_sent[PRIO_CRITICAL]
    assert ch.send(enc.heartbeat_encode(2, 3, 0, 0, 0))  # over budget, and still sent
    assert ch.stats.tx_sent[PRIO_CRITICAL] == before + 1
    assert link.channels[1].stats.tx_dropped == [0, 0, 0]  # the other channel has its own budget
    assert ch.stats.tx_dropped_types["PARAM_VALUE"] == ch.stats.tx_dropped[PRIO_OTHER]
