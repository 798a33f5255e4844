"""SocketCAN error frames: what the controller reported, as Linux's ``linux/can/error.h`` lays it out.

An error frame's id carries its classes (bits of ``CAN_ERR_*``), its data the
details; python-can keeps the class bits in ``arbitration_id`` (an 11-bit id).
"""

from __future__ import annotations

import can

# Classes, in the error frame's can_id.
TX_TIMEOUT, LOSTARB, CRTL, PROT, TRX, ACK, BUSOFF, BUSERROR, RESTARTED = (
    0x001, 0x002, 0x004, 0x008, 0x010, 0x020, 0x040, 0x080, 0x100)
# Controller states, in data[1] of a CRTL frame.
CRTL_RX_OVERFLOW, CRTL_TX_OVERFLOW, CRTL_RX_WARNING, CRTL_TX_WARNING, CRTL_RX_PASSIVE, CRTL_TX_PASSIVE, \
    CRTL_ACTIVE = 0x01, 0x02, 0x04, 0x08, 0x10, 0x20, 0x40

_CLASSES = ((BUSOFF, "bus-off"), (TX_TIMEOUT, "transmit timeout"), (LOSTARB, "arbitration lost"),
            (PROT, "protocol violation"), (TRX, "transceiver fault"), (ACK, "no acknowledgement"),
            (BUSERROR, "bus error"), (RESTARTED, "controller restarted"))
_CRTL = ((CRTL_TX_PASSIVE, "transmit error-passive"), (CRTL_RX_PASSIVE, "receive error-passive"),
         (CRTL_TX_WARNING, "transmit error warning"), (CRTL_RX_WARNING, "receive error warning"),
         (CRTL_TX_OVERFLOW, "transmit buffer overflow"), (CRTL_RX_OVERFLOW, "receive buffer overflow"),
         (CRTL_ACTIVE, "back to error-active"))
# Reports that are no error of the bus: arbitration lost (routine when several nodes send at once), the
# controller restarted, or back to error-active.
_NOT_ERRORS = LOSTARB | RESTARTED


def describe(msg: can.Message) -> str:
    """What an error frame says, e.g. "bus-off" or "controller: transmit error-passive"; "unclassified"
    for a frame with no class bit set."""
    cls = msg.arbitration_id
    parts = [text for bit, text in _CLASSES if cls & bit]
    if cls & CRTL:
        state = msg.data[1] if len(msg.data) > 1 else 0
        parts.append("controller: " + (", ".join(t for bit, t in _CRTL if state & bit) or "problem"))
    return "; ".join(parts) or "unclassified"


def counts_as_error(msg: can.Message) -> bool:
    """Whether an error frame reports an error of the bus (not a lost arbitration, a restart or a recovery)."""
    cls = msg.arbitration_id & ~_NOT_ERRORS
    if cls & CRTL:
        state = msg.data[1] if len(msg.data) > 1 else 0
        if state and not state & ~CRTL_ACTIVE and not cls & ~CRTL:
            return False  # only "back to error-active"
    return bool(cls) or not msg.arbitration_id  # an unclassified frame counts: nothing says it is harmless


def is_recovery(msg: can.Message) -> bool:
    """The controller is back on the bus: restarted, or back to error-active."""
    if not msg.is_error_frame:
        return False
    state = msg.data[1] if len(msg.data) > 1 else 0
    return bool(msg.arbitration_id & RESTARTED or (msg.arbitration_id & CRTL and state & CRTL_ACTIVE))


def is_bus_off(msg: can.Message) -> bool:
    """The controller has left the bus: no frame of ours reaches a motor until it is restarted."""
    return bool(msg.is_error_frame and msg.arbitration_id & BUSOFF)


def error_frame(classes: int, controller_state: int = 0) -> can.Message:
    """An error frame as the kernel reports it (for the mock bus and tests)."""
    return can.Message(arbitration_id=classes, is_error_frame=True, is_extended_id=False,
                       data=bytes([0, controller_state, 0, 0, 0, 0, 0, 0]))
