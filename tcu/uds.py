"""The TCU node's UDS endpoint: ISO 15765-2 (can-isotp) on the node's port, the server of :mod:`shiftbench.tcu.diagnostics`.

The physical request ID and the functional one are side channels of the node's
:class:`~shiftbench.port.Port` (``Port.side``): the port's receive path hands each of
their frames here, in the node's own thread, between the contract frames it reads
-- no second reader of the bus, no thread beside the control loop.  Each frame
drives can-isotp's ``TransportLayerLogic`` one step (``process``, no blocking
read); a request that completes is answered by the server at once and the
response's first frame sent.  The rest of a long response goes out as the tester's
flow control frames arrive, or at the end of each control cycle (the tester's
STmin is kept at cycle granularity).  What one frame costs is bounded by one
request's work (measured at load 7 on two cores: 30 µs for TesterPresent, 140 µs for six
live values) and is not part of the control cycle's compute time: the cycle runs when its plant
frames are in, whatever diagnostic frames came between them (benchmarks/bench_diag.py).
"""
from __future__ import annotations

import collections

import can
import isotp

from ..dbc.diagnostics import Identifiers, identifiers
from .diagnostics import DiagnosticServer

__all__ = ["UdsEndpoint", "attach", "ISOTP_PARAMS"]

#: can-isotp parameters of the TCU: classic CAN frames padded to 8 bytes, no flow-control pauses asked of testers
ISOTP_PARAMS = {"tx_data_length": 8, "tx_padding": 0xCC, "blocksize": 0, "stmin": 0, "max_frame_size": 4095}


def _to_isotp(msg: can.Message) -> isotp.CanMessage:
    return isotp.CanMessage(arbitration_id=msg.arbitration_id, data=msg.data, dlc=msg.dlc,
                            extended_id=msg.is_extended_id, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)


class UdsEndpoint:
    """The UDS server of ``node`` behind ISO-TP on its port: physical and functional addressing."""

    def __init__(self, node, ids: Identifiers | None = None, server: DiagnosticServer | None = None):
        self.ids = ids = ids or identifiers()
        self.node = node
        self.server = server or DiagnosticServer(node, ids)
        self._queues = {ids.request: collections.deque(), ids.functional: collections.deque()}
        self._stacks = {rx: isotp.TransportLayerLogic(
            rxfn=(lambda timeout, q=q: _to_isotp(q.popleft()) if q else None), txfn=self._send,
            address=isotp.Address(isotp.AddressingMode.Normal_11bits, txid=ids.response, rxid=rx),
            error_handler=self._transport_error, params=ISOTP_PARAMS) for rx, q in self._queues.items()}
        self.physical = self._stacks[ids.request]
        self.transport_errors = 0
        self._sending = False      # a response is under way (the rest of it waits for flow control or STmin)
        for rx in self._queues:
            node.port.side[rx] = self.take

    @property
    def frame_ids(self):
        """The standard IDs this endpoint receives (a node's receive filter must pass them)."""
        return tuple(self._queues)

    def _send(self, msg: isotp.CanMessage):
        self.node.port.send_frame(can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                              is_extended_id=False, is_fd=msg.is_fd,
                                              bitrate_switch=msg.bitrate_switch))

    def _transport_error(self, error):
        self.transport_errors += 1   # a tester's broken transfer: can-isotp drops it, the tester times out

    def take(self, msg: can.Message):
        """A frame of a diagnostic ID (``Port.side``): one ISO-TP step, a complete request answered."""
        self._queues[msg.arbitration_id].append(msg)
        self.poll()

    def poll(self):
        for rx, stack in self._stacks.items():
            stack.process()
            while stack.available():
                response = self.server.handle(stack.recv(), functional=rx == self.ids.functional)
                if response is not None:
                    self.physical.send(response)
        self._sending = self.physical.transmitting()
        if self._sending:
            self.physical.process()
            self._sending = self.physical.transmitting()

    def after_cycle(self):
        """The end of a control cycle (``TcuNode.diagnostics``): freeze frames, the S3 timer, a response's rest."""
        self.server.after_cycle()
        if self._sending:
            self.physical.process()
            self._sending = self.physical.transmitting()


def attach(node, ids: Identifiers | None = None) -> UdsEndpoint:
    """Serve UDS on ``node``'s port (``node.diagnostics``, in place of an endpoint it had); returns the endpoint."""
    if node.diagnostics is not None:
        for rx in node.diagnostics.frame_ids:
            node.port.side.pop(rx, None)
    node.diagnostics = endpoint = UdsEndpoint(node, ids)
    return endpoint
